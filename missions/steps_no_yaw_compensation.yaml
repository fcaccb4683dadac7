# Paper Fig. 2 -- multi-step response WITHOUT the yaw compensator (eqs. 12-13 off).
#
# Hover at z = 1 m, yaw to 60 deg while hovering (t = 2 s), then steps of 1 m on x, y and z
# (up) and back, 8 s apart (the position loop, 0.27 Hz / zeta 0.86, settles in ~5 s).
# Horizontal steps happen at yaw 60 deg, so the rotation of v matters.
# What should be seen: at yaw 60 deg the x and y commands act along rotated axes, so a step
# on one horizontal axis visibly disturbs the other and both depart from the ideal response.
# Compare with steps.yaml (same mission, compensator on). With v rotated by psi the linear
# PD loop is stable only up to psi ~72 deg (at 60 deg one mode has zeta ~0.18), and the
# attitude loop's lag eats some of that margin: in the full loop at 60 deg the horizontal
# error grows as a ~0.4 Hz oscillation until the vehicle is lost (at 45 deg it stays
# bounded: ~18 % max error). z is decoupled by the feedforward and only suffers at the end.

name: fig2-steps-no-yaw-compensation
description: "Fig. 2: x, y, z steps of 1 m at yaw 60 deg, yaw compensator off"
duration_s: 60
seed: 0

reference:
  kind: steps
  start: {x: 0, y: 0, z: 1, psi_deg: 0}     # E-frame, z up; m and deg
  steps:                                    # absolute values from t_s on; others hold
    - {t_s: 2, psi_deg: 60}                 # yaw while hovering
    - {t_s: 10, x: 1}
    - {t_s: 18, y: 1}
    - {t_s: 26, z: 2}
    - {t_s: 34, x: 0}
    - {t_s: 42, y: 0}
    - {t_s: 50, z: 1}

controller:
  rate_hz: 250
  attitude: {natural_frequency_hz: 4.24, damping: 1.0}
  position: {natural_frequency_hz: 0.27, damping: 0.86}
  integral: {x: false, y: false, z: false}  # PD
  integral_pole_ratio: 1.0
  yaw_compensation: false                   # the only change from steps.yaml
  estimates: {mass_scale: 1.0, inertia_scale: 1.0, thrust_factor_scale: 1.0,
              drag_factor_scale: 1.0}

vehicle:
  physics_rate_hz: 1000                     # 4 physics steps per control period
  # start: defaults to reference.start (hovering at z = 1 m)

sensors:
  noise: true

check:                                      # nothing to check: this run is meant to be
  axes: []                                  # worse than steps.yaml
  rms_fraction: 0.02
  max_fraction: 0.08
