# Trajectory tracking (not a paper figure; shows the full flat output, yaw included, being
# tracked with the exact feedforward of eqs. 4 and 9).
#
# Hover at z = 1 m, climb to 2 m (t = 0-5 s), fly a figure-eight at z = 2 m (t = 5-30 s:
# x over +-1 m, y over +-0.6 m, crossing itself at the origin) while the yaw swings to
# +60 deg on the first lobe and -60 deg on the second, descend back to the start point and
# hover (t = 30-35 s), then 5 s more to settle.
# Waypoints every 2.5 s, sampled from x = sin(phi), y = 0.6 sin(2 phi), psi = 60 sin(phi) deg
# with phi advancing slowly at the ends. The quintic spline is clamped (zero velocity and
# acceleration at the ends) so the trajectory starts and ends at rest; peak speed ~0.5 m/s,
# peak acceleration ~0.35 m/s^2, peak yaw rate ~20 deg/s.
# What should be seen: x, y, z and psi follow the reference with errors of a few cm / deg.

name: figure8
description: "Figure-eight of 2 m x 1.2 m at z = 2 m with yaw +-60 deg, quintic spline"
duration_s: 40                              # last waypoint + 5 s
seed: 0

reference:
  kind: spline
  start: {x: 0, y: 0, z: 1, psi_deg: 0}     # E-frame, z up; m and deg (= first waypoint)
  waypoints:
    - {t_s: 0, x: 0, y: 0, z: 1, psi_deg: 0}
    - {t_s: 2.5, x: 0, y: 0, z: 1.5, psi_deg: 0}
    - {t_s: 5, x: 0, y: 0, z: 2, psi_deg: 0}
    - {t_s: 7.5, x: 0.208, y: 0.244, z: 2, psi_deg: 12.475}
    - {t_s: 10, x: 0.669, y: 0.597, z: 2, psi_deg: 40.148}
    - {t_s: 12.5, x: 0.995, y: 0.125, z: 2, psi_deg: 59.671}
    - {t_s: 15, x: 0.743, y: -0.597, z: 2, psi_deg: 44.589}
    - {t_s: 17.5, x: 0, y: 0, z: 2, psi_deg: 0}
    - {t_s: 20, x: -0.743, y: 0.597, z: 2, psi_deg: -44.589}
    - {t_s: 22.5, x: -0.995, y: -0.125, z: 2, psi_deg: -59.671}
    - {t_s: 25, x: -0.669, y: -0.597, z: 2, psi_deg: -40.148}
    - {t_s: 27.5, x: -0.208, y: -0.244, z: 2, psi_deg: -12.475}
    - {t_s: 30, x: 0, y: 0, z: 2, psi_deg: 0}
    - {t_s: 32.5, x: 0, y: 0, z: 1.5, psi_deg: 0}
    - {t_s: 35, x: 0, y: 0, z: 1, psi_deg: 0}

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
  physics_rate_hz: 1000

sensors:
  noise: true

check:                                      # no steps here: fractions of the range of the
  axes: [x, y, z]                           # reference on each axis
  rms_fraction: 0.02
  max_fraction: 0.08
