"""Rosbag2 recordings: one storage layer (locate, MCAP/sqlite3 walk, decompress), RigSample
columns, the message types, the crash-safe writer, and info/recover/export.
May import: numpy, rosbags, mcap, yaml; no other core package."""
