# Paper Fig. 5 (PID) -- robustness: the controller's mass estimate is 20 % low, integral on z.
#
# Hover at z = 1 m, then a 1 m step up on z at t = 2 s; x, y and yaw hold.
# The thrust is computed with m_hat = 0.8 m, so the altitude error sees the constant
# exogenous term (m_hat - m) g / m; the integral (pole at -omega_n, integral_pole_ratio 1)
# cancels it: the vehicle sags at first (in a 1-D estimate the error against the ideal
# response peaks at ~0.26 m) and then converges to the reference.
# What should be seen: the offset of mass_low_pd.yaml (~0.85 m) goes to zero.

name: fig5-mass-low-pid
description: "Fig. 5: mass estimate 20 % low, PID on altitude: offset goes to zero"
duration_s: 40
seed: 0

reference:
  kind: steps
  start: {x: 0, y: 0, z: 1, psi_deg: 0}     # E-frame, z up; m and deg
  steps:
    - {t_s: 2, z: 2}

controller:
  rate_hz: 250
  attitude: {natural_frequency_hz: 4.24, damping: 1.0}
  position: {natural_frequency_hz: 0.27, damping: 0.86}
  integral: {x: false, y: false, z: true}   # PID on altitude, PD on x and y
  integral_pole_ratio: 1.0
  yaw_compensation: true
  estimates: {mass_scale: 0.8, inertia_scale: 1.0, thrust_factor_scale: 1.0,
              drag_factor_scale: 1.0}

vehicle:
  physics_rate_hz: 1000

sensors:
  noise: true

# Loose tolerances (fractions of the 1 m step): a 1-D estimate of the error against the ideal
# PID response gives ~0.05 rms and ~0.26 max; the PD case (~0.84 rms, ~0.91 max) fails them.
check:
  axes: [x, y, z]
  rms_fraction: 0.15
  max_fraction: 0.6
