# The default scenario: carry the box 0.7 m sideways, no obstacles.
# Every field not given here takes its default (see diagrams/scenario.py).
name: default
start:
  xyz: [0.55, 0.35, 0.45]
  rpy_deg: [0.0, 0.0, 0.0]
target:
  xyz: [0.55, -0.35, 0.45]
  rpy_deg: [0.0, 0.0, 0.0]
controller:
  policy: !TrustSafeStopConfig {}
simulation:
  duration_s: 100.0
  seed: 0
