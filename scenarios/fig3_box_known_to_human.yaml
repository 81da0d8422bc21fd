# The paper's Fig. 3: a box between Z = 0.35 m and 0.57 m that only the human
# knows stands in the straight path; both know the wall at Y = -0.2 m (the
# half-space Y < -0.2 m). The human follows the robot until it comes near
# the box, then leads over it. With mpc_only the robot, unaware of the box,
# keeps pulling toward it; with trust_safe_stop it yields to the human.
# The paper gives only the box's Z range and the wall; the box stands midway,
# 6 cm from the object at the start and 5 cm at the target.
name: fig3_box_known_to_human
start:
  xyz: [0.55, 0.55, 0.45]
  rpy_deg: [0.0, 0.0, 0.0]
target:
  xyz: [0.55, 0.04, 0.45]
  rpy_deg: [0.0, 0.0, 0.0]
obstacles:
  - name: box
    kind: box
    known_by: human
    center: [0.32, 0.29, 0.46]
    size: [0.20, 0.10, 0.22]
  - name: wall
    kind: wall
    known_by: both
    point: [0.0, -0.2, 0.0]
    normal: [0.0, -1.0, 0.0]
human:
  model: !BlendedHumanConfig {leadership: 0.0}
controller:
  policy: !TrustSafeStopConfig {}
simulation:
  duration_s: 60.0
  seed: 3
