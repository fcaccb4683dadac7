# Paper Fig. 3 (small amplitude) -- the Fig. 2 step sequence scaled to 0.5 m.
#
# Hover at z = 1 m, yaw to 60 deg while hovering (t = 2 s), then 0.5 m steps on x, y and
# z (up), x and y back, at the same times as steps_large.yaml (no z step down: see there).
# What should be seen: the response divided by the amplitude coincides with that of
# steps_large.yaml (and with the ideal response): the flatness-based feedforward
# linearizes the loop, so the shape does not depend on the amplitude.

name: fig3-steps-small
description: "Fig. 3: x, y, z steps of 0.5 m at yaw 60 deg"
duration_s: 50
seed: 0

reference:
  kind: steps
  start: {x: 0, y: 0, z: 1, psi_deg: 0}     # E-frame, z up; m and deg
  steps:                                    # absolute values from t_s on; others hold
    - {t_s: 2, psi_deg: 60}                 # yaw while hovering
    - {t_s: 10, x: 0.5}
    - {t_s: 18, y: 0.5}
    - {t_s: 26, z: 1.5}
    - {t_s: 34, x: 0}
    - {t_s: 42, y: 0}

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

check:                                      # fractions of the 0.5 m step amplitude
  axes: [x, y, z]
  rms_fraction: 0.02
  max_fraction: 0.08
