# Test mission (tests/test_sitl_gcs.py): hover 10 m up with one yaw step, long enough for a
# ground station to connect, download parameters and measure stream rates while it flies.
#
# Not a paper figure, and not in missions/ (the shipped missions all start at 1 m). The
# vehicle starts on its rail at the reference start (10 m up), so z holds 10 m throughout:
# LOCAL_POSITION_NED.z = -10 and GLOBAL_POSITION_INT.relative_alt = 10000 mm.

name: test-hover-10m
description: "hover at z = 10 m, yaw 30 deg at t = 2 s (ground-station test)"
duration_s: 120
seed: 0

reference:
  kind: steps
  start: {x: 0, y: 0, z: 10, psi_deg: 0}
  steps:
    - {t_s: 2, psi_deg: 30}

check:
  axes: []
