# 1-DOF pitch rig with a Stuart-Landau test plant: a subcritical Hopf at -12 deg and a cyclic
# fold at -14 deg, with hysteresis between them.
#
# A test plant of the sweep analysis (psr_ros.core.emulation.plant_stuart_landau): the quintic Hopf
# normal form
#   z' = (mu + i omega) z + b |z|^2 z - c |z|^4 z,   theta = trim(delta_e) + Re z,
#   mu = m (delta_e - delta_e_H)  (the fixed point is stable below the Hopf),
# driven by a white pitch-acceleration disturbance and the Hawk rig's tunnel turbulence.
# Exact ground truth: cycles at |z|^2 = (b +- sqrt(b^2 + 4 c mu)) / (2 c); the subcritical
# Hopf at mu = 0 (hopf_deg), the cyclic fold at mu = -b^2/(4c) (fold_deg) with amplitude
# sqrt(b / (2c)) (fold_amplitude_deg); b and c follow from these. In (-14, -12) deg the trim and
# the large cycle are both stable, separated by the unstable cycle. Above -12 deg the large
# cycle is the only attractor, up to 0 deg and beyond (7.6 deg at 0 deg).
#
# Units: SI, angles in radians, except keys ending in _deg (degrees) or _per_deg.
rig:
  name: stuart_landau_sub
  dof: 1
  sample_rate_hz: 100

  # Control-based continuation (psr_ros.core.cbc): the feedback
  #   delta_e = delta_e0 + K_p (theta* - theta) + K_d (theta*' - theta')
  # is designed from aero/model/air (K_d = added_damping / b, K_p = added_stiffness w^2 / b,
  # b = qSc Cme / I) and must keep the margins below, with the servo delay and lag, for every
  # open-loop damping down to design_damping and effectiveness factors in [min, max].
  # The servo's 20 ms delay, the 30 ms lag and the one-sample hold cost ~40 deg of phase at the
  # pitch frequency, which caps the damping a PD loop can add: these margins are what it keeps.
  cbc:
    design_damping: -1.5        # 1/s: D = -2 mu: -0.8 at -11 deg, the top of the explored range
    added_damping: 6.0          # 1/s added by K_d at nominal effectiveness
    added_stiffness: 0.1        # fraction of w^2 added by K_p (more costs phase margin)
    effectiveness_min: 0.5      # the trim slope over the explored range: 0.51..1.23 x nominal
    effectiveness_max: 1.5
    phase_margin_deg: 20.0      # least phase margin, deg
    gain_margin_db: 3.5         # least gain margin each way, dB
    max_control_deg: 8.0        # abort when |delta_e - delta_e0| exceeds this, deg
    max_tracking_error_deg: 4.0 # abort when |theta - theta*| exceeds this (loss of lock), deg

  # Geometry, servo, sensors, stops and turbulence of the Hawk rig, copied from hawk_1dof.yaml
  # (documented there; the rig loader has no include mechanism, and a test checks that these
  # sections stay equal to the Hawk rig's). aero is the Hawk plant's linearisation, kept only
  # for tools that need a complete set; it does not describe this plant.
  air: {density: 1.225, speed: 20.0}
  model: {mass: 1.8, pitch_inertia: 0.0343, wing_area: 0.078, chord: 0.135}
  aero: {CL0: 0.95, CLV: 0.0, CLa: 4.0, CLq: 5.0, CLe: 0.4, Cm0: 0.0, CmV: 0.0, Cma: -0.5111,
         Cmq: -8.76, Cme: -0.669, CD0: 0.03, k: 0.083, alpha_ref: 0.21817,
         delta_e_ref: -0.087266}
  # safe: -20 deg (rad), not the Hawk's -5 deg: this plant oscillates everywhere above the
  # fold at -14 deg, and the disarmed rig should rest on a stable trim with no cycle.
  servo: {delay: 0.02, rate_limit: 5.0, min: -0.523599, max: 0.174533, safe: -0.349066,
          overshoot: 0.003, time_constant: 0.03}
  sensors: {theta_noise: 0.00087266, q_noise: 0.0043633, gamma_noise: 0.0, adc_bits: 16,
            theta_range: 0.785398, q_range: 3.490659, gamma_range: 0.785398}
  limits: {theta: 0.698132, gamma: 0.0}
  turbulence: {intensity: 0.02, bandwidth: 1.0, alpha_gust: 0.003}

  plant_1dof:
    structure: stuart_landau
    criticality: subcritical
    # Trim and omega of Table 1 of the Hawk rig (the knots of hawk_1dof.yaml), PCHIP.
    delta_e_deg:  [10.0, 5.0, 0.0, -5.0, -10.0, -15.0, -20.0, -25.0, -30.0]
    trim_deg:     [-9.1, -1.9, 5.3, 12.5, 18.5, 20.9, 22.8, 25.6, 28.4]
    omega:        [5.0, 5.4, 5.8, 6.2, 7.7, 8.6, 8.6, 8.6, 8.6]          # rad/s
    hopf_deg: -12.0
    fold_deg: -14.0
    # Jump amplitudes: 5.66 deg (sqrt 2 x 4) at the Hopf, 4 deg at the fold; the unstable cycle
    # is 1.46 deg at -12.5, 2.17 deg at -13, 3.53 deg at -13.9 deg.
    fold_amplitude_deg: 4.0
    # m = 0.4 1/s per deg as in stuart_landau_super.yaml: mu = -0.8 1/s at the fold; fixed-point
    # rate 0.1 1/s at 0.25 deg from the Hopf; the stable cycle relaxes at 5.2 1/s at -12.5 deg,
    # 0.9 1/s at -13.9 deg (0 at the fold). Quasi-static limit: 1.44x the paper's rate.
    growth_slope_per_deg: 0.4
    # sigma_a, rad s^-2 Hz^-1/2, as in stuart_landau_super.yaml. Alone it makes the trim wander
    # by sigma_a/(2 omega sqrt|mu|) rms: 0.08 deg at -16, 0.04 deg at -25 deg. With the Hawk
    # turbulence: 0.16 deg at -25, 0.23 deg at -16, 0.28 deg at -14.5 deg (simulated), and
    # 0.5 deg in the middle of the band (-13 deg, fixed-point rate 0.4 1/s), where the unstable
    # cycle is only ~1.5-2 deg away: an increasing sweep can leave the trim for the large cycle
    # a few tenths of a degree before the Hopf, as the Hawk rig does inside its band.
    acceleration_noise: 0.03
