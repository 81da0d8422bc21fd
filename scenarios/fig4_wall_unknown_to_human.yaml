# The paper's Fig. 4: one simulated wall at Y = -0.2 m that only the robot
# knows. The human leads the object to the goal along the straight path,
# unaware that it crosses the wall. The wall is a panel standing in the plane
# Y = -0.2 m (a thin box, 1.2 m wide, from Z = 0.30 m to 0.60 m): a wall the
# shortest path can cross, as in the paper, whereas a half-space could not
# lie between two free points. Without safe stop the robot, trusting the
# human less and less, helps them into the wall; with safe stop it brakes.
name: fig4_wall_unknown_to_human
start:
  xyz: [0.55, 0.35, 0.45]
  rpy_deg: [0.0, 0.0, 0.0]
target:
  xyz: [0.55, -0.55, 0.45]
  rpy_deg: [0.0, 0.0, 0.0]
obstacles:
  - name: wall
    kind: box
    known_by: robot
    center: [0.55, -0.2, 0.45]
    size: [1.2, 0.02, 0.30]
human:
  model: !BlendedHumanConfig {leadership: 1.0}
controller:
  policy: !TrustSafeStopConfig {}
simulation:
  duration_s: 60.0
  seed: 4
