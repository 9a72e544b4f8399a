# Tanh-envelope limit-cycle model of the 1/16-scale BAe Hawk on the 1-DOF pitch rig.
# Reconstructed Table 1 of Davidson, Lowenberg & di Bernardo, "Experimental analysis and
# modelling of limit cycles in a dynamic wind-tunnel rig" (2003), Sec. V.B.
#
# The printed table is OCR-damaged: minus signs on delta_e were dropped and the columns are
# scrambled. The column order (delta_e | trim | sets | omega | K) is fixed by the -20 deg row,
# which matches the prose and the Fig. 14e caption (k = 1, omega = 8.6 rad/s).
# "read" = taken from the paper's table or text; "inferred" = chosen here, not in the paper.
#
# Units: angles in deg (keys ending in _deg, set amplitudes), omega in rad/s, k in 1/s.
# sets: [amplitude_deg, S|U] of every invariant set but the bounding cycle a_max; the first is
# the trim fixed point (amplitude 0).
limit_cycle_model:
  a_max_deg: 50.0        # inferred: the paper gives no number, only "encompass all attainable theta"
  extrapolation: error
  interpolation: sqrt_at_bifurcations  # inferred: the paper interpolates linearly everywhere
  provenance: >-
    Davidson, Lowenberg & di Bernardo 2003, Table 1 (5-deg rows; the paper's own 0.1-deg
    tabulation is not published). Signs of delta_e restored; columns reconstructed.
  rows:
    - {delta_e_deg: -25.0, trim_deg: 25.6, omega: 8.6, k: 1.0, sets: [[0.0, S]],
       provenance: "read: delta_e, trim, 0 S; omega and k placed by the column reconstruction"}
    - {delta_e_deg: -20.0, trim_deg: 22.8, omega: 8.6, k: 1.0,
       sets: [[0.0, S], [3.6, U], [6.4, S]],
       provenance: "read: all values (matches the prose and Fig. 14e)"}
    - {delta_e_deg: -15.0, trim_deg: 20.9, omega: 8.6, k: 1.0, sets: [[0.0, U], [5.5, S]],
       provenance: "read: all values (omega printed as '86')"}
    - {delta_e_deg: -10.0, trim_deg: 18.5, omega: 7.7, k: 0.4, sets: [[0.0, U], [0.9, S]],
       provenance: "read: all values"}
    - {delta_e_deg: -5.0, trim_deg: 12.5, omega: 6.2, k: 0.5, sets: [[0.0, S]],
       provenance: "read: all values"}
    - {delta_e_deg: 0.0, trim_deg: 5.3, omega: 5.8, k: 0.8, sets: [[0.0, U], [2.0, S]],
       provenance: "read: all values"}
  # cycles_on: the side in delta_e (lower = more negative) on which the cycle(s) exist.
  bifurcations:
    - {delta_e_deg: -21.0, kind: fold, cycles_on: higher, amplitude_deg: 5.0,
       provenance: "location read (text: cyclic fold at about -21 deg, jump to the fixed point);
         amplitude inferred (midway between the 3.6 U and 6.4 S cycles at -20)"}
    - {delta_e_deg: -19.5, kind: hopf, cycles_on: lower,
       provenance: "read: subcritical Hopf at -19.5 deg; the 3.6 U cycle is born from the fixed
         point, which is stable below it"}
    - {delta_e_deg: -8.0, kind: hopf, cycles_on: lower,
       provenance: "inferred: supercritical Hopf of the large cycle, in (-10, -5) by the table;
         the prose's -12 is where the cycle became visible above the turbulence"}
    - {delta_e_deg: -2.5, kind: hopf, cycles_on: higher,
       provenance: "inferred: Hopf of the small cycle near theta = 5 deg (point d), in (-5, 0)"}
