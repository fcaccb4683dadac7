# Paper Fig. 3 (large amplitude) -- the Fig. 2 step sequence scaled to 5 m.
#
# Hover at z = 1 m, yaw to 60 deg while hovering (t = 2 s), then 5 m steps on x, y and
# z (up to 6 m), x and y back, at the same times as steps_small.yaml. There is no z step
# down: a 5 m step down asks for ~14 m/s^2 downwards, more than free fall gives, and no
# quadrotor flies that linearly (the rotors only push).
# What should be seen: the response divided by the amplitude coincides with that of
# steps_small.yaml and with the ideal response. The initial PD demand of a 5 m step is
# ~14.4 m/s^2: horizontal steps tilt the vehicle ~55 deg and the z step up needs ~2.5x
# hover thrust (the rotors give ~5.3x).

name: fig3-steps-large
description: "Fig. 3: x, y, z steps of 5 m at yaw 60 deg"
duration_s: 50
seed: 0

reference:
  kind: steps
  start: {x: 0, y: 0, z: 1, psi_deg: 0}     # E-frame, z up; m and deg
  steps:                                    # absolute values from t_s on; others hold
    - {t_s: 2, psi_deg: 60}                 # yaw while hovering
    - {t_s: 10, x: 5}
    - {t_s: 18, y: 5}
    - {t_s: 26, z: 6}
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

check:                                      # fractions of the 5 m step amplitude
  axes: [x, y, z]
  rms_fraction: 0.02
  max_fraction: 0.08
