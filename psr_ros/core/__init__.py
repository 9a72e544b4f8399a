"""ROS-free science core: numpy/scipy only, usable offline on bags."""
