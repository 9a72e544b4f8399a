"""The tanh-envelope limit-cycle model of Davidson, Lowenberg & di Bernardo: its table, the
model (prediction, attractors, C_m), the table builder from sweep records, offline products.
May import: numpy, scipy, yaml; core.rig, core.sweep, core.bag."""
