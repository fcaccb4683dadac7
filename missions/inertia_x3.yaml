# Paper Fig. 4 -- robustness: the controller's inertias are 3x the real ones.
#
# steps.yaml (1 m steps on x, y, z at yaw 60 deg, yaw compensator on) with
# controller.estimates.inertia_scale = 3: the attitude gains are 3x too large for the real
# vehicle, so the real attitude loop has sqrt(3) x the designed natural frequency and
# sqrt(3) x the damping (faster, overdamped).
# What should be seen: still stable, and the position response stays close to the ideal
# one (hence the looser rms tolerance, 4 % instead of 2 %).

name: fig4-inertia-x3
description: "Fig. 4: steps.yaml with inertia estimates 3x the true values"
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
  yaw_compensation: true
  estimates: {mass_scale: 1.0, inertia_scale: 3.0, thrust_factor_scale: 1.0,
              drag_factor_scale: 1.0}

vehicle:
  physics_rate_hz: 1000                     # 4 physics steps per control period
  # start: defaults to reference.start (hovering at z = 1 m)

sensors:
  noise: true

check:                                      # fractions of the 1 m step amplitude
  axes: [x, y, z]
  rms_fraction: 0.04
  max_fraction: 0.08
