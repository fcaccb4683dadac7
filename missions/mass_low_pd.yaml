# Paper Fig. 5 (PD) -- robustness: the controller's mass estimate is 20 % low, no integral.
#
# Hover at z = 1 m, then a 1 m step up on z at t = 2 s; x, y and yaw hold.
# The thrust is computed with m_hat = 0.8 m, so the altitude error sees the constant
# exogenous term (m_hat - m) g / m and, with the loop gain also scaled by m_hat / m, PD
# settles below the reference by g (m / m_hat - 1) / kp = 9.81 * 0.25 / (2 pi 0.27)^2
# ~= 0.85 m (the vehicle sags right from t = 0, before the step).
# What should be seen: z settles ~0.85 m below the reference, on both levels.
# Compare with mass_low_pid.yaml (integral action on z removes the offset).

name: fig5-mass-low-pd
description: "Fig. 5: mass estimate 20 % low, PD on altitude: steady offset ~0.85 m"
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
  integral: {x: false, y: false, z: false}  # PD
  integral_pole_ratio: 1.0
  yaw_compensation: true
  estimates: {mass_scale: 0.8, inertia_scale: 1.0, thrust_factor_scale: 1.0,
              drag_factor_scale: 1.0}

vehicle:
  physics_rate_hz: 1000

sensors:
  noise: true

check:                                      # z is expected to miss by ~0.85 m: not checked
  axes: [x, y]                              # x, y must hold still (fractions of the 1 m step)
  rms_fraction: 0.02
  max_fraction: 0.08
