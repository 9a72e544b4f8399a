# One converged point of a control-based continuation run: an open-loop invariant set of the
# rig (an equilibrium or a periodic orbit, stable or unstable) held by non-invasive control.
int8 KIND_EQUILIBRIUM = 0
int8 KIND_CYCLE = 1
int8 STABILITY_UNKNOWN = -1
int8 UNSTABLE = 0
int8 STABLE = 1

std_msgs/Header header      # stamp: ROS time at which the point converged
uint32 branch_id            # index of the branch in this run (equilibria first)
int8 kind                   # KIND_*
float64 delta_e             # rad, mean tailplane deflection: the open-loop parameter value
float64 delta_e_std_error   # rad
float64 theta               # rad, the equilibrium, or the cycle's mean pitch
float64 amplitude           # rad, first-harmonic amplitude of θ (0 for equilibria)
float64 amplitude_std_error # rad
float64 omega               # rad/s, cycle frequency (equilibria: the eigenvalue's imaginary part)
float64[] harmonics_cos     # rad, a_k of θ for k = 1..n (θ = θ̄ + Σ a_k cos kφ + b_k sin kφ)
float64[] harmonics_sin     # rad, b_k
float64 residual            # rad of tailplane: invasiveness left (harmonics k >= 1 of the control)
float64 noise_level         # rad: the noise-determined level the residual was tested against
int8 stability              # STABLE / UNSTABLE / STABILITY_UNKNOWN (open loop)
float64 rig_time            # s of rig time spent on the point
