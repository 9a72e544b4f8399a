"""Stability and control derivatives of the 2-DOF pendulum rig (Gatto): the Lagrangian model
with strut tare, and the output-error identification with its delay search and campaigns.
May import: numpy, scipy; core.rig, core.bag."""
