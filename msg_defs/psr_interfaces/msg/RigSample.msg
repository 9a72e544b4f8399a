# One DAQ sample of the pendulum support rig. SI units, angles in rad (REP 103).

# Bit flags of `status`.
uint16 STATUS_ARMED = 1            # servo follows commands
uint16 STATUS_LIMIT_THETA = 2      # pitch gimbal stop hit (disarms)
uint16 STATUS_LIMIT_GAMMA = 4      # heave gimbal stop hit (disarms)
uint16 STATUS_ESTOP = 8            # emergency stop latched (disarmed until rig/reset_estop)
uint16 STATUS_WATCHDOG = 16        # command watchdog expired: tailplane at the safe deflection
uint16 STATUS_STALE_LINK = 32      # serial link lost or silent; sample is the last good one
uint16 STATUS_CLAMPED = 64         # last command clamped to the servo envelope
uint16 STATUS_SEQ_GAP = 128        # one or more rig frames were lost before this sample

std_msgs/Header header      # stamp = ROS time of acquisition (the rig clock mapped to the host's)
builtin_interfaces/Time rig_stamp  # the rig's own sample time, s since the link first saw it
uint32 seq                  # rig frame counter; gaps mean lost samples
float64 theta               # rad, pitch angle to horizontal
float64 q                   # rad/s, rate gyro
float64 gamma               # rad, heave angle (0 on a 1-DOF rig)
float64 gamma_dot           # rad/s
float64 delta_e             # rad, measured tailplane deflection
float64 delta_e_cmd         # rad, commanded deflection in force at this sample
float64 airspeed            # m/s
uint16 status               # bit flags STATUS_*
