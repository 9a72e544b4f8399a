"""psr_ros: operate a dynamic wind-tunnel pendulum support rig and analyse its records."""

__version__ = '0.1.0'
