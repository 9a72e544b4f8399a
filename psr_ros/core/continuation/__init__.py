"""Numerical continuation of the models' equilibria and periodic orbits (pseudo-arclength,
bifurcation detection and location) and the continuation problems of the rig's models.
May import: numpy, scipy; core.limit_cycle, core.derivatives, core.emulation."""
