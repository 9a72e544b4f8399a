# 1-DOF (pitch) rig with the 1/16-scale BAe Hawk model.
#
# Source: Davidson, Lowenberg & di Bernardo 2003, "Experimental analysis and modelling of limit
# cycles in a dynamic wind-tunnel rig", Sec. III (rig) and Table 1 (bifurcation structure,
# as reconstructed: the OCR lost the minus signs of the tailplane angles).
#
# Units: SI, angles in radians, except keys ending in _deg (degrees), _deg2 (deg^2) or
# _deg2_per_deg. Degree values are given in the comments for the reader.
rig:
  name: hawk_1dof
  dof: 1
  sample_rate_hz: 100          # Hz: "all sampling was performed at 100 Hz"

  air:
    density: 1.225             # kg/m^3, assumed (not given in the paper)
    speed: 20.0                # m/s: all tests at 20 m/s

  model:
    mass: 1.8                  # kg: "weight of the model without gimbal is 1.8 kg"
    pitch_inertia: 0.0343      # kg m^2, balanced about the pivot (trifilar suspension)
    wing_area: 0.078           # m^2
    chord: 0.135               # m, mean aerodynamic chord

  # Linear derivatives about the reference (delta_e_ref = -5 deg, where the fixed point is
  # stable and far from every bifurcation). The 1-DOF rig's real pitching moment is the
  # nonlinear one defined by plant_1dof below; these Cm values are its linearisation there
  # (Plant1Dof.linear_derivatives: Cma = -I w^2/(qbar S c), Cmq from D(0), Cme from the trim
  # slope), and the lift/drag values are assumed, for tools that need a complete set.
  aero:
    CL0: 0.95                  # assumed: CLa * alpha_ref + 0.07
    CLV: 0.0
    CLa: 4.0                   # per rad, assumed (aspect ratio 4.8)
    CLq: 5.0                   # assumed
    CLe: 0.4                   # per rad, assumed
    Cm0: 0.0                   # at trim by definition
    CmV: 0.0                   # the plant's moment scales with qbar only
    Cma: -0.5111               # per rad  (omega = 6.2 rad/s)
    Cmq: -8.760                # per rad, with q c/(2V)  (D(0) = 2.22 1/s)
    Cme: -0.6690               # per rad  (trim slope -1.32 deg/deg)
    CD0: 0.03                  # assumed
    k: 0.083                   # assumed: 1/(pi e AR), e = 0.8
    alpha_ref: 0.21817         # rad = 12.5 deg, the trim at delta_e_ref
    delta_e_ref: -0.087266     # rad = -5 deg

  servo:
    delay: 0.02                # s, assumed: one 50 Hz PWM frame of a miniature RC servo
    rate_limit: 5.0            # rad/s (~290 deg/s), assumed for a loaded miniature servo
    min: -0.523599             # rad = -30 deg; tests used 0 to -25 deg (static tests: > -50)
    max: 0.174533              # rad = +10 deg (static tests up to +10 deg)
    safe: -0.087266            # rad = -5 deg: a stable trim (12.5 deg) with no cycle nearby
    overshoot: 0.003           # rad after a 10 deg step (assumed: a slight overshoot)
    time_constant: 0.03        # s, assumed servo lag

  sensors:
    theta_noise: 0.00087266    # rad = 0.05 deg: carbon-film potentiometer accuracy, used as 1-sigma
    q_noise: 0.0043633         # rad/s = 0.25 deg/s: rate-gyro accuracy, used as 1-sigma
    gamma_noise: 0.0           # rad: no heave freedom
    adc_bits: 16               # dSPACE DS1103 16-bit ADCs
    theta_range: 0.785398      # rad = +-45 deg full scale (assumed)
    q_range: 3.490659          # rad/s = +-200 deg/s full scale (assumed)
    gamma_range: 0.785398      # rad, unused on this rig

  limits:
    theta: 0.698132            # rad = +-40 deg, assumed: the paper gives no stop; its static
                               # tests covered -10 < alpha < 35 deg, so the stops lie beyond
    gamma: 0.0                 # rad: no heave freedom

  # Optional. First-order Gauss-Markov processes (see plant_1dof.TunnelTurbulence).
  turbulence:
    intensity: 0.02            # sigma_u/V: "turbulence level of approximately 2% at 20 m/s"
    bandwidth: 1.0             # Hz, "low-frequency tunnel turbulence" (assumed corner)
    alpha_gust: 0.003          # rad = 0.17 deg sigma of the alpha gust (assumed; larger values
                               # make the model jump across the unstable cycle well inside the
                               # hysteresis band, as the paper reports, and blur its edges)

  # Optional: the tailplane doublets of damping-dwell plans (StartSweep dwell_delta_e; the
  # analysis is psr_ros.core.sweep.damping_dwells). At each level: spacing, then per doublet
  # +amplitude for half_period, -amplitude for half_period, and spacing of free response.
  damping_dwells:
    amplitude_deg: 0.5         # deg: a ~1.2 deg free response near the onsets, 3.5x the
                               # turbulence-driven wander there (0.3-0.37 deg); the damping's
                               # growth with amplitude is in the fitted (Landau) decay, and
                               # 0.25 deg left the responses in the wander. Linear pitch bound
                               # 8 |Cme/Cma| a = 5.2 deg, far inside the 40 deg stops
    half_period: 0.5           # s: ~pi/omega (omega 6.0-6.7 rad/s on the fixed-point range), so
                               # the doublet's three steps add in phase; the servo slews and
                               # settles an edge in 0.09 s
    spacing: 8.0               # s of free response: near both onsets the responses decay at
                               # >= 0.4 1/s in this tunnel (turbulence adds damping), so 8 s is
                               # > 3 e-folds, down to the turbulence level
    doublets_per_dwell: 25     # the error of a level's damping falls as 1/sqrt(count); 25 take
                               # 3.8 min per level

  # Control-based continuation (psr_ros.core.cbc): the feedback
  #   delta_e = delta_e0 + K_p (theta* - theta) + K_d (theta*' - theta')
  # is designed from aero/model/air (K_d = added_damping / b, K_p = added_stiffness w^2 / b,
  # b = qSc Cme / I) and must keep the margins below, with the servo delay and lag, for every
  # open-loop damping down to design_damping and effectiveness factors in [min, max].
  # The servo's 20 ms delay, the 30 ms lag and the one-sample hold cost ~40 deg of phase at the
  # pitch frequency, which caps the damping a PD loop can add: these margins are what it keeps.
  cbc:
    design_damping: -1.5        # 1/s: D(0) reaches -1.1 on (-19.5, -7.5) deg; unstable cycles ~-0.9
    added_damping: 6.0          # 1/s added by K_d at nominal effectiveness
    added_stiffness: 0.1        # fraction of w^2 added by K_p (more costs phase margin)
    effectiveness_min: 0.5      # the trim slope over the explored range: 0.51..1.23 x nominal
    effectiveness_max: 1.5
    phase_margin_deg: 20.0      # least phase margin, deg
    gain_margin_db: 3.5         # least gain margin each way, dB
    max_control_deg: 8.0        # abort when |delta_e - delta_e0| exceeds this, deg
    max_tracking_error_deg: 4.0 # abort when |theta - theta*| exceeds this (loss of lock), deg

  # Optional, dof 1 only: the physics twin (psr_ros.core.emulation.plant_energy_radius) and its bifurcation
  # structure; the single source of its numbers. See docs/emulator_ground_truth.md.
  #   theta'' = (V/Vo)^2 [-omega^2 (theta - trim) - D(rho) theta'],
  #   rho = (theta - trim)^2 + (theta'/omega)^2, D vanishing on every cycle's circle.
  plant_1dof:
    # Knots of the three PCHIP tables below (largest first), deg. Table 1 rows at 0..-25;
    # +10, +5 and -30 extend them linearly to the servo range.
    delta_e_deg:  [10.0, 5.0, 0.0, -5.0, -10.0, -15.0, -20.0, -25.0, -30.0]
    trim_deg:     [-9.1, -1.9, 5.3, 12.5, 18.5, 20.9, 22.8, 25.6, 28.4]   # Table 1 trim
    omega:        [5.0, 5.4, 5.8, 6.2, 7.7, 8.6, 8.6, 8.6, 8.6]          # rad/s, Table 1
    # kappa, 1/s, interpolated geometrically: chosen so that each Table 1 row's stable
    # attractor has an amplitude decay rate near the paper's 2K (K = 0.8, 0.5, 0.4, 1.0, 1.0,
    # 1.0). It is large where two bifurcations are close (the damping factors are small
    # there); the rates vanish at the Hopf points whatever kappa is.
    damping_gain: [1.6, 3.2, 16.0, 175.0, 28.0, 1.2, 1.35, 7.6, 6.8]
    damping_limit: 6.0         # 1/s, bound of D (far field: damping ratio 0.35..0.6)
    root_scale_deg2: 12.0      # deg^2, regularises the normalisation of the damping factors
    small_cycle:               # cycles about theta ~ 5 deg at small |delta_e| (point d)
      hopf_deg: -2.5           # supercritical Hopf, in (-5, 0) by Table 1
      reference: {delta_e_deg: 0.0, amplitude_deg: 2.0}    # Table 1: 2 deg S at 0
    large_cycle:
      supercritical_hopf_deg: -7.5    # onset, in (-10, -5) by Table 1 (0.9 deg at -10)
      onset_gain_deg2_per_deg: 0.324  # d(A^2)/d(-delta_e) at onset: A = 0.57 sqrt(-7.5 - de)
      subcritical_hopf_deg: -19.5     # the fixed point regains stability below this
      fold_deg: -21.0                 # stable and unstable cycles meet and vanish
      fold_amplitude_deg: 6.8         # amplitude where they meet
      fold_width_deg: 4.0             # delta_e scale over which the cycles' separation grows
      stable_amplitude:               # Table 1 (and -17.5 to keep the branch monotone)
        delta_e_deg: [-10.0, -15.0, -17.5, -20.0]
        amplitude_deg: [0.9, 5.5, 5.7, 6.4]
      unstable_amplitude: {delta_e_deg: -20.0, amplitude_deg: 3.6}   # Table 1
    stops:                     # padded gimbal stops at +-limits.theta
      omega: 60.0              # rad/s, contact stiffness as a frequency
      damping_ratio: 0.5
