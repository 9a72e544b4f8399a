# State of the quasi-static tailplane sweep manager.
std_msgs/Header header
string state                # idle, settling, ramping, dwelling, holding, returning, done, aborted
float64 delta_e             # rad, deflection commanded now
float64 delta_e_target      # rad, end of the current leg
int8 direction              # -1 decreasing delta_e, +1 increasing, 0 stationary
float32 progress            # 0..1 over the whole run
string run_id
