"""Control-based continuation (CBC) of the 1-DOF pitch rig: the stabilising feedback, the Fourier
measurement, the noninvasiveness solvers, continuation and special points.
May import: numpy, scipy; core.rig, core.emulation."""
