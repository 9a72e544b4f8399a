# 2-DOF (heave + pitch) pendulum support rig with the QinetiQ M2370 model, inverted.
#
# Source: Gatto 2009, "Application of a pendulum support test rig for aircraft stability
# derivative estimation", Secs. II-III, with its slips corrected (strut diameter in m, the
# counterbalance arm; see the notes per key). Values marked "assumed" are not in the paper and
# were chosen to reproduce the responses it quotes.
#
# Units: SI, angles in radians; degree values are given in the comments for the reader.
rig:
  name: m2370_2dof
  dof: 2
  sample_rate_hz: 1000         # Hz: "sampled via 16-bit precision at 1000 Hz"

  air:
    density: 1.225             # kg/m^3, assumed
    speed: 26.0                # m/s, V_o

  model:
    mass: 10.0                 # kg, assumed (not given)
    pitch_inertia: 1.653       # kg m^2 (+-0.053), trifilar suspension
    wing_area: 0.30            # m^2, assumed (not given)
    chord: 0.40                # m, assumed (not given)

  strut:
    pivot_to_model: 1.26       # m, r
    mass: 5.18                 # kg
    cg_from_pivot: 0.31        # m, r_st
    # The tare coefficients were measured on a full-length dummy strut (1.65 m x 0.0381 m), so
    # they refer to its whole frontal area. In the tunnel only the r = 1.26 m below the pivot
    # is in the stream; with a uniform load along it, the moment about the pivot is
    # qbar d r^2/2 C_D = qbar S_st r_cp C_D with r_cp = r^2 / (2 * 1.65) = 0.481 m (assumed).
    cp_from_pivot: 0.481       # m, r_cp
    frontal_area: 0.062865     # m^2 = 0.0381 m x 1.65 m
    lift_poly: [0.844, 0.001, -0.927, -0.018]   # C_L,st(gamma), gamma in rad, gamma^3 first
    drag_poly: [-0.845, 0.017, 0.791]           # C_D,st(gamma), gamma in rad, gamma^2 first

  # The one value of g every weight below is converted with.
  site:
    gravity: 9.80665           # m/s^2, standard gravity (assumed: the tunnel's g is not given)

  # 40 N on an arm fixed 90 deg aft of the strut, above the roof; its mass follows with
  # site.gravity. The paper's "5.5 cm" arm gives 2.2 N m, far less than the ~22 N m drag moment
  # (model 12.0 + strut 9.9 N m at trim); x = 0.524 m gives the quoted static heave angle
  # gamma = 0.5 deg at trim (alpha = eta = -1.6 deg, C_L = -0.087, C_D = 0.0768). z is the
  # strut's length above the pivot, 1.65 - 1.26 = 0.39 m (assumed). Heave stiffness then
  # 110 N m/rad, I_gamma = 18.1 kg m^2, heave frequency 2.46 rad/s.
  counterbalance:
    weight: 40.0               # N ("a 40 N weight")
    x: 0.524                   # m aft of the strut axis
    z: 0.39                    # m above the roof pivot

  # Linear model (Gatto Eq. 14) about the trim alpha = eta = -1.6 deg. C_L is positive towards
  # the floor (the inverted model's own lift direction).
  aero:
    CL0: -0.087                # trim C_L quoted with C_D = 0.077 (Fig. 9)
    CLV: 0.0                   # the paper finds C_LV ~ 0
    CLa: 2.9                   # per rad, assumed (low aspect ratio diamond wing; C_L = -0.6
                               # at alpha = -12.6 deg with eta = +9 deg)
    CLq: 3.0                   # per rad, assumed (poorly determined on this rig)
    CLe: 0.3                   # per rad, assumed
    Cm0: 0.0                   # trimmed at the reference
    CmV: 0.0                   # the paper finds C_mV ~ 0
    Cma: -0.35                 # per rad, assumed: short-period frequency 3.2 rad/s
    Cmq: -6.0                  # per rad, assumed: pitch damping ratio ~0.2
    Cme: -1.0                  # per rad, assumed: a +10 deg x 0.2 s impulse from trim then
                               # drives alpha to ~-12.3 deg (C_L -0.63, C_D 0.17) about
                               # 0.35 s after the impulse, as quoted (-12.6 deg, -0.6, 0.16;
                               # Fig. 9); peak speed change ~0.7 m/s
    CD0: 0.075                 # from the two (C_L, C_D) pairs quoted
    k: 0.236                   # from the same pairs: (-0.087, 0.077), (-0.6, 0.16)
    alpha_ref: -0.0279253      # rad = -1.6 deg
    delta_e_ref: -0.0279253    # rad = -1.6 deg (eta)

  servo:
    delay: 0.05                # s, assumed transport delay (the paper scans 0.01-0.4 s)
    rate_limit: 3.0            # rad/s (~170 deg/s), assumed: the servos struggled under load
    min: -0.349066             # rad = -20 deg (impulses of +-10 deg about trim; assumed range)
    max: 0.349066              # rad = +20 deg
    safe: -0.0279253           # rad = -1.6 deg, the trim
    overshoot: 0.0436332       # rad = 2.5 deg after the 10 deg step back to trim (paper)
    time_constant: 0.02        # s, assumed

  sensors:
    theta_noise: 0.0017453     # rad = 0.1 deg, assumed (inclinometer +-0.1 deg calibration)
    q_noise: 0.0043633         # rad/s = 0.25 deg/s, assumed (no rate gyro is mentioned)
    gamma_noise: 0.0017453     # rad = 0.1 deg, assumed
    adc_bits: 16               # 16-bit acquisition
    theta_range: 1.047198      # rad = +-60 deg full scale (assumed, beyond the stops)
    q_range: 3.490659          # rad/s = +-200 deg/s (assumed)
    gamma_range: 1.047198      # rad = +-60 deg (assumed)

  limits:
    theta: 0.785398            # rad = +-45 deg gimbal limits
    gamma: 0.785398            # rad = +-45 deg

  turbulence:
    intensity: 0.0025          # "turbulence intensity rated at 0.25%"
    bandwidth: 1.0             # Hz, assumed
    alpha_gust: 0.0025         # rad, assumed (isotropic: sigma_w / V_o = intensity)
