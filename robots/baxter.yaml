# Baxter's right arm drawing with a whiteboard marker on a vertical 0.4 × 0.3 m board
# (docs/design.md §5). Joint commands go to a JSON Lines file in the run directory; for a real
# robot set transport to {name: ros} (docs/baxter.md).
name: baxter
description: Rethink Baxter, right arm, whiteboard marker on a vertical board (Pinocchio IK + Ruckig stream).
backend:
  name: arm
  params:
    # -- the robot: example-robot-data's Baxter, its right arm's seven joints -----------
    urdf: baxter
    base_frame: base
    tip_frame: right_gripper
    joints: [right_s0, right_s1, right_e0, right_e1, right_w0, right_w1, right_w2]
    pen_mount: {offset: [0.0, 0.0, 0.12], axis: [0.0, 0.0, 1.0]}  # tip 12 cm past right_gripper along its z
    board:                      # base frame, metres
      center: [0.82, -0.70, 0.25]
      normal: [-1.0, 0.0, 0.0]  # out of the board, toward the robot
      up: [0.0, 0.0, 1.0]
    pen_lift: 0.03              # pen-up height, m
    approach_speed: 0.05        # touch-down and lift speed, m/s
    # position_limits / max_velocity: the URDF's unless narrowed here (7 values, s0 … w2).
    # No published acceleration / jerk limits exist: these are deliberately moderate
    # (MoveIt's Baxter config uses 1 rad/s² for planning; the drawing needs a few).
    max_acceleration: [4.0, 4.0, 4.0, 4.0, 8.0, 8.0, 8.0]      # rad/s²
    max_jerk: [150.0, 150.0, 150.0, 150.0, 300.0, 300.0, 300.0]  # rad/s³
    control_rate: 100           # Hz
    lookahead: 0.02             # s: the reference is jerk-limited, so a short look-ahead tracks best
    smoothing: 0.01             # s: removes the first-order controller's chatter
    max_joint_step: 0.2         # rad between neighbouring path samples
    start_posture: [-1.01, -0.69, 0.56, 2.13, -1.50, -1.13, -0.17]  # pen 15 cm before the board centre
    transport: {name: file, params: {}}
canvas: {width: 0.4, height: 0.3}   # the board's drawing area, metres
pen: {width: 0.003, speed: 0.2, lift_seconds: 1.2}     # 3 mm whiteboard marker at 0.2 m/s: 12 m of line in 60 s, ink coverage ≈ 0.3
# lift_seconds: up and down again, 2 × pen_lift / approach_speed (0.03 m at 0.05 m/s): a lift costs 24 cm of drawing
draw:
  controller: cfec
  dynamics: single_integrator
  duration: 60
  dt: 0.005
  coefficients: 40
  sample: portrait
  contrast: auto
  seed: 0
