"""The `psr` command: one entry point, one module per subcommand group."""
