"""The rig and its link: the serial protocol, the host's link state, the tailplane guard,
the rig clock's mapping to ROS time, and the rig configuration every other part reads.
May import: numpy, yaml; no other core package."""
