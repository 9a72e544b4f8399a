"""Thin ROS 2 nodes: parameters, topics, timers and services around a call into the core."""
