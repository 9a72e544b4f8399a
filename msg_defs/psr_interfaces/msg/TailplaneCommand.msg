# A tailplane (stabilator) deflection request. The driver clamps it to the servo envelope.
std_msgs/Header header
float64 delta_e             # rad
string source               # who asked (node name, "sweep", "impulse", ...)
