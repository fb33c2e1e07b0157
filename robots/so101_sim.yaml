# The low-cost SO-101 arm (example-robot-data's so101.urdf: five arm joints, the gripper held
# still) drawing the portrait on a small table-top board in a PyBullet simulation
# (docs/arms.md). Five joints for the 5-D pen task: exactly determined, no redundancy. The pen
# is clamped across the gripper (perpendicular to wrist_roll's axis): along that axis the roll
# would be the free one and the arm would be a joint short.
name: so101_sim
description: SO-101 (five joints) in a PyBullet simulation, pen across the gripper, small table-top board (ink.png, camera.png).
backend:
  name: arm_sim
  params:
    urdf: so101                 # example-robot-data
    tip_frame: gripper_frame_link
    joints: [shoulder_pan, shoulder_lift, elbow_flex, wrist_flex, wrist_roll]
    pen_mount: {offset: [0.06, 0.0, 0.0], axis: [1.0, 0.0, 0.0]}  # 6 cm out across the gripper
    board:                      # base frame (base_link), m: on the table, front left of the robot
      center: [0.358, 0.199, -0.015]   # from `ergoframe place --robot so101_sim`
      normal: [0.0, 0.0, 1.0]
      up: [1.0, 0.0, 0.0]
    # The URDF's 10 rad/s is not a hobby servo's: 3 rad/s, and moderate acceleration and jerk.
    max_velocity: [3.0, 3.0, 3.0, 3.0, 3.0]
    max_acceleration: [8.0, 8.0, 8.0, 8.0, 8.0]
    max_jerk: [300.0, 300.0, 300.0, 300.0, 300.0]
    pen_lift: 0.01               # m: a table-top pen needs little lift
    approach_speed: 0.05
    start_distance: 0.05
    control_rate: 100
    lookahead: 0.05
    smoothing: 0.01
    start_posture: null         # found by IK: pen start_distance above the board centre, pointing at it
    physics_substeps: 3
    board_margin: 0.03
    camera: {fov: 40, width: 640, height: 480}  # placed from the board (in front, to the side, above)
canvas: {width: 0.064, height: 0.08}
pen: {width: 0.0004, speed: 0.07, lift_seconds: 0.8}   # a 0.4 mm fineliner, ~1/165 of the sheet's width
# A line that wide lets the ~240 s of planned drawing cover a photo's tones, as on baxter_sim
# (docs/arms.md, "The other four arms"); lift_seconds: a lift, up and down again, as the timing
# made it before the hop (≈ 0.35 s each way).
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
  double_integrator: {max_acceleration: 1.0}
  single_integrator: {}
controllers:
  # as on baxter_sim: aim at the tones half the time can lay, broad tones fading before the
  # features where that is short, no short gap drawn through target lighter than tone 0.3, over
  # darker target gaps up to 0.4 lift lengths drawn through, strokes shorter than two pen widths
  # dropped, pen-up travel counted half (docs/arms.md, "The other four arms"; docs/photos.md,
  # sections 6, 7 and 9)
  cfec: {ink_budget: 0.5, flatten: 0.03, through_tone: 0.3, lift_gap: 0.4, min_stroke: 0.0008, pen_up_weight: 0.5}
