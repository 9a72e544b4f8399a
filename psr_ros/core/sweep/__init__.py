"""Quasi-static sweeps: the sweep and damping-dwell plan, the experimental bifurcation
analysis with its onset fits and error bars, and the damping-dwell analysis.
May import: numpy, scipy; core.rig."""
