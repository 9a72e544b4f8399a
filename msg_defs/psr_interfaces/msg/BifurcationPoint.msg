# A point of an experimental bifurcation (orbit) diagram.
uint8 FIXED_POINT = 0
uint8 CYCLE_MAX = 1
uint8 CYCLE_MIN = 2

std_msgs/Header header
float64 delta_e             # rad
float64 theta               # rad
uint8 kind                  # FIXED_POINT, CYCLE_MAX or CYCLE_MIN
int8 direction              # -1 decreasing delta_e, +1 increasing
