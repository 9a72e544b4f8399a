# State of the quasi-static tailplane sweep manager.
std_msgs/Header header
string state                # idle, settling, ramping, dwelling, doublet, free_response,
                            # holding, done, aborted
float64 delta_e             # rad, deflection commanded now
float64 delta_e_target      # rad, end of the current leg (a dwell plan: the current level)
int8 direction              # -1 decreasing delta_e, +1 increasing, 0 stationary
float32 progress            # 0..1 over the whole run
string run_id
int32 dwell_index           # dwell plan: level being approached or held (0-based); -1 none
int32 doublet_index         # dwell plan: doublet at that level (0-based; its free_response
                            # follows with the same index); -1 none
