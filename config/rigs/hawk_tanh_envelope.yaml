# 1-DOF pitch rig whose plant is the tanh-envelope limit-cycle model of Table 1.
#
# A test plant of the sweep analysis (psr_ros.core.emulation.plant_tanh_envelope): the model of
# Davidson, Lowenberg & di Bernardo 2003, "Experimental analysis and modelling of limit cycles
# in a dynamic wind-tunnel rig", Sec. V, as an ODE: theta = trim(delta_e) + Psi sin(chi),
# chi' = omega, and the amplitude follows the model's logistic envelope law
# Psi' = (K/Delta)(Psi - A)(Psi - A_u) between the table's invariant sets (A_u rule), driven
# by a white pitch-acceleration disturbance and the Hawk rig's tunnel turbulence. Trim, omega,
# K and the sets come from the table, the single source of those numbers. Exact ground truth:
# the table's bifurcations (small-cycle Hopf -2.5, large-cycle Hopf -8, subcritical Hopf
# -19.5, cyclic fold -21 deg at 5 deg), every set relaxing at the rate 2K.
#
# Units: SI, angles in radians.
rig:
  name: hawk_tanh_envelope
  dof: 1
  sample_rate_hz: 100

  # Geometry, servo, sensors, stops and turbulence of the Hawk rig, copied from hawk_1dof.yaml
  # (documented there; the rig loader has no include mechanism, and a test checks that these
  # sections stay equal to the Hawk rig's). aero is the Hawk plant's linearisation, kept only
  # for tools that need a complete set; it does not describe this plant.
  air: {density: 1.225, speed: 20.0}
  model: {mass: 1.8, pitch_inertia: 0.0343, wing_area: 0.078, chord: 0.135}
  aero: {CL0: 0.95, CLV: 0.0, CLa: 4.0, CLq: 5.0, CLe: 0.4, Cm0: 0.0, CmV: 0.0, Cma: -0.5111,
         Cmq: -8.76, Cme: -0.669, CD0: 0.03, k: 0.083, alpha_ref: 0.21817,
         delta_e_ref: -0.087266}
  servo: {delay: 0.02, rate_limit: 5.0, min: -0.523599, max: 0.174533, safe: -0.087266,
          overshoot: 0.003, time_constant: 0.03}
  sensors: {theta_noise: 0.00087266, q_noise: 0.0043633, gamma_noise: 0.0, adc_bits: 16,
            theta_range: 0.785398, q_range: 3.490659, gamma_range: 0.785398}
  limits: {theta: 0.698132, gamma: 0.0}
  turbulence: {intensity: 0.02, bandwidth: 1.0, alpha_gust: 0.003}

  plant_1dof:
    structure: tanh_envelope
    table: ../models/hawk_table1.yaml     # relative to this file's folder
    # sigma_a, rad s^-2 Hz^-1/2, as in the Stuart-Landau rigs. The table's envelope rates are
    # slow (2K = 0.8-1 1/s from -5 to -10 deg), so alone it makes the trim wander by
    # sigma_a/(2 omega sqrt(2K)) rms: 0.13 deg at -5 and -7.5, 0.07 deg at -22 deg (simulated);
    # with the Hawk turbulence 0.26 deg at -5 and -7.5, 0.21 deg at -20 to -25 deg, against the
    # Hawk rig's 0.19-0.33 deg. The large cycle (0.45 deg at -8.5, 0.64 deg at -9 deg) stands
    # out of that wander from about 1 deg below its Hopf.
    acceleration_noise: 0.03
