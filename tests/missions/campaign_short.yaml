# Test mission (tests/test_campaign.py): a 6 s flight with one 1 m step in x at yaw 0, short
# so that a campaign of a dozen runs takes seconds. The step at t = 0.5 s leaves 5.5 s, about
# one settling time of the position loop (0.27 Hz / zeta 0.86).

name: test-campaign-short
description: "6 s, one 1 m step in x (campaign tests)"
duration_s: 6
seed: 0

reference:
  kind: steps
  start: {x: 0, y: 0, z: 1, psi_deg: 0}
  steps:
    - {t_s: 0.5, x: 1}

check:
  axes: [x]
