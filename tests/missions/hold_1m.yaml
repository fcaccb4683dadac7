# Test mission (tests/test_sitl_failsafe.py): hover 1 m up, the offboard is killed in flight.
#
# Low on purpose: after the kill the vehicle's failsafe levels and descends (0.7 m/s above
# 1 m, 0.28 m/s below), so landing from 1 m takes about 4 s of simulated time. No yaw step,
# so the vehicle lands facing north, where takeoff_1m.yaml starts. Long (120 s) so that even
# in lockstep, tens of times faster than real time, it flies for some wall-clock seconds.

name: test-hold-1m
description: "hover at z = 1 m (failsafe test: the offboard is killed while it flies)"
duration_s: 120
seed: 0

reference:
  kind: steps
  start: {x: 0, y: 0, z: 1, psi_deg: 0}
  steps:
    - {t_s: 100, x: 0.5}

check:
  axes: []
