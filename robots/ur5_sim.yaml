# Universal Robots UR5 (example-robot-data's ur5_robot.urdf, six joints) drawing the portrait
# on a table-top board in a PyBullet simulation (docs/arms.md). Six joints for a 5-D pen task:
# one redundant degree of freedom, the roll about the pen (wrist_3 turns about the tool axis),
# left to the IK's null-space pull toward mid-range.
name: ur5_sim
description: Universal Robots UR5 in a PyBullet simulation, pen on the tool flange, table-top board (ink.png, camera.png).
backend:
  name: arm_sim
  params:
    urdf: ur5_robot             # example-robot-data
    tip_frame: tool0            # the tool flange
    joints: [shoulder_pan_joint, shoulder_lift_joint, elbow_joint, wrist_1_joint, wrist_2_joint, wrist_3_joint]
    pen_mount: {offset: [0.0, 0.0, 0.10], axis: [0.0, 0.0, 1.0]}  # pen 10 cm out of the flange
    board:                      # base frame (base_link), m: on the table in front of the robot
      center: [0.45, 0.0, 0.0]
      normal: [0.0, 0.0, 1.0]
      up: [1.0, 0.0, 0.0]
    # ±2π position limits are the URDF's; they are narrowed to ±π so the IK's mid-range pull
    # keeps the wrist away from full turns (any posture is reachable inside ±π).
    position_limits: [[-3.14, 3.14], [-3.14, 3.14], [-3.14, 3.14], [-3.14, 3.14], [-3.14, 3.14], [-3.14, 3.14]]
    # UR publishes no joint acceleration/jerk limits: moderate ones, as for Baxter.
    max_velocity: [2.0, 2.0, 2.0, 3.0, 3.0, 3.0]
    max_acceleration: [4.0, 4.0, 4.0, 8.0, 8.0, 8.0]
    max_jerk: [150.0, 150.0, 150.0, 300.0, 300.0, 300.0]
    pen_lift: 0.01               # m: a table-top pen needs little lift
    approach_speed: 0.1         # m/s, straight down onto the board and off it
    control_rate: 100
    lookahead: 0.05
    smoothing: 0.01
    start_posture: null         # found by IK: pen start_distance above the board centre, pointing at it
    physics_substeps: 3
    board_margin: 0.03
    camera: {fov: 40, width: 640, height: 480}  # placed from the board (in front, to the side, above)
canvas: {width: 0.25, height: 0.3}
pen: {width: 0.0015, speed: 0.2, lift_seconds: 0.6}   # a 1.5 mm marker, ~1/165 of the sheet's width
# A line that wide lets the ~240 s of planned drawing cover a photo's tones, as on baxter_sim
# (docs/arms.md, "The other four arms"); lift_seconds: a lift, up and down again, as the timing
# made it before the hop (≈ 0.3 s each way).
draw:
  controller: cfec
  dynamics: double_integrator
  duration: 240
  max_duration: 480         # a photo whose tones need more than 240 s gets 480 s: docs/photos.md, section 8
  dt: 0.01
  coefficients: 80
  sample: portrait
  contrast: auto
  detail: 2                 # sharpen small dark features (eyes, glasses, a mouth): docs/photos.md, section 5
  seed: 0
dynamics:
  double_integrator: {max_acceleration: 3.0}
  single_integrator: {}
controllers:
  # as on baxter_sim: aim at the tones half the time can lay, broad tones fading before the
  # features where that is short, no short gap drawn through target lighter than tone 0.3, over
  # darker target gaps up to 0.4 lift lengths drawn through, strokes shorter than two pen widths
  # dropped, pen-up travel counted half (docs/arms.md, "The other four arms"; docs/photos.md,
  # sections 6, 7 and 9)
  cfec: {ink_budget: 0.5, flatten: 0.03, through_tone: 0.3, lift_gap: 0.4, min_stroke: 0.003, pen_up_weight: 0.5}
