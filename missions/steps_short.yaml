# Fig. 2, short -- exists for the real-time SITL test (tests/test_sitl_offboard.py), which
# flies it on the wall clock (vehicle without --lockstep) and so takes its duration_s.
#
# Same conventions as steps.yaml: hover at z = 1 m, yaw to 60 deg while hovering (t = 1 s),
# then one horizontal step of 1 m on x (at yaw 60 deg, so the rotation of v matters) and one
# vertical step of 1 m on z (up), each with 8 s to settle (the position loop, 0.27 Hz /
# zeta 0.86, settles in ~5 s).
# What should be seen: each axis follows its ideal response closely. In real time the
# command answering state k may land after the vehicle advanced (one period late), so the
# check below is Fig. 2's (RMS 2 %, max 8 % of the step) doubled.

name: fig2-steps-short
description: "Fig. 2, short: x and z steps of 1 m at yaw 60 deg, for the real-time test"
duration_s: 20
seed: 0

reference:
  kind: steps
  start: {x: 0, y: 0, z: 1, psi_deg: 0}     # E-frame, z up; m and deg
  steps:                                    # absolute values from t_s on; others hold
    - {t_s: 1, psi_deg: 60}                 # yaw while hovering
    - {t_s: 4, x: 1}
    - {t_s: 12, z: 2}

controller:
  rate_hz: 250
  attitude: {natural_frequency_hz: 4.24, damping: 1.0}
  position: {natural_frequency_hz: 0.27, damping: 0.86}
  integral: {x: false, y: false, z: false}  # PD
  integral_pole_ratio: 1.0
  yaw_compensation: true
  estimates: {mass_scale: 1.0, inertia_scale: 1.0, thrust_factor_scale: 1.0,
              drag_factor_scale: 1.0}

vehicle:
  physics_rate_hz: 1000                     # 4 physics steps per control period
  # start: defaults to reference.start (hovering at z = 1 m)

sensors:
  noise: true

check:                                      # fractions of the 1 m step amplitude
  axes: [x, y, z]                           # (y has no step: not checked)
  rms_fraction: 0.04                        # Fig. 2's 0.02 doubled for real time
  max_fraction: 0.16                        # Fig. 2's 0.08 doubled for real time
