# Output of the limit-cycle (tanh-envelope) model estimator for one rig sample.
std_msgs/Header header      # stamp = the sample it was computed from
float64 theta               # rad, one-step-ahead prediction for the next sample
float64 q                   # rad/s, one-step-ahead prediction for the next sample
float64 theta_ddot          # rad/s^2, model pitch acceleration at this sample
float64 cm                  # pitching-moment coefficient at this sample
float64 delta_e             # rad, deflection the model used
float64 theta_trim          # rad, trim (fixed point) at delta_e
float64 amplitude_target    # rad, target invariant set A
float64 amplitude_from      # rad, repelling set A_u the state leaves
float64 omega               # rad/s
float64 k                   # 1/s, envelope rate constant K
float64 tau                 # s, envelope time
float64 phi                 # rad, phase
float64 innovation_theta    # rad, measured minus last prediction
float64 innovation_q        # rad/s, measured minus last prediction
