"""Figures rendered from analysis result dataclasses (matplotlib Agg, no pyplot state)."""
