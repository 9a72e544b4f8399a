# A tailplane (stabilator) deflection request. The driver clamps it to the servo envelope.
std_msgs/Header header      # stamp: ROS time from which it applies (zero: at once; at most 2 s ahead)
float64 delta_e             # rad
string source               # who asked (node name, "sweep", "impulse", ...)
