# Test mission (tests/test_sitl_failsafe.py): take off from the ground to 1 m and hold.
#
# Flown by a new offboard after the failsafe landed the vehicle: it starts on the ground
# (z = 0) like the vehicle, but wherever the failsafe put it down, so no paper tolerance is
# checked (the test checks the bounds and the end state instead). The 1 m step up comes at
# t = 1 s; 12 s leave the position loop (0.27 Hz) time to settle at (0, 0, 1 m).

name: test-takeoff-1m
description: "take off from the ground: z 0 -> 1 m at t = 1 s, hold"
duration_s: 12
seed: 1

reference:
  kind: steps
  start: {x: 0, y: 0, z: 0, psi_deg: 0}
  steps:
    - {t_s: 1, z: 1}

check:
  axes: []
