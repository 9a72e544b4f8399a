"""Control-based continuation (CBC) of the 1-DOF pitch rig: feedback design, solvers, branches.
Owns the stabilising feedback, the Fourier measurement, the noninvasiveness solvers, continuation
and special points; imports numpy, scipy and other psr_ros.core modules only (no rclpy, nodes, cli).
"""
