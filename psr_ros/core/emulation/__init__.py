"""The rig emulator's physics and firmware: the plants (the Hawk twin and the test plants of
other structure), servo, turbulence and sensors, offline sweep records and excitation inputs.
May import: numpy, scipy; core.rig, core.sweep, core.limit_cycle, core.derivatives, core.bag."""
