"""The ROS-free science, one subpackage per concept (each says what it owns and may import).

Shared by all: bifurcation_kind (the names of bifurcations), progress (progress bars),
yaml_strict (YAML that refuses duplicate keys). Nothing here imports rclpy, a node, the CLI or a
figure: nodes/, cli/ and figures/ import the core, never the reverse.
"""
