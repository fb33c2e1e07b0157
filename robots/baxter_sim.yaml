# Baxter's right arm drawing the portrait on a vertical board in a PyBullet simulation
# (docs/design.md §5): the arm backend's IK, timing and Ruckig stream, executed by
# position-controlled joints at 300 Hz physics; ink is left where the simulated tip touches
# the board. Writes ink.png, camera.png (and animation.gif with frames: N) besides the
# usual run files. Every parameter is described in ArmSimParams (arm_sim/params.py).
#
# The drawing is about the size of the other arm profiles' (docs/arms.md, Speed): 240 s of
# planned drawing on a 25 × 30 cm portrait-shaped sheet with a 1.5 mm felt-tip marker (the ~30 m
# of line an arm draws in that time covers a busy photo's tones only with a wide line:
# docs/photos.md, baxter_sim), K = 80 so the eyes, nose and mouth get coefficients of their own,
# the image sharpened (draw.detail: 2) so they stand out. A pen with inertia (double integrator,
# turn radius v²/a ≈ 13 mm) draws smooth strokes the arm can follow. The arm's limits and the ink
# model's ~530 pen lifts (hops 1 cm off the board, at 10 cm/s near it: the simulated board is
# exactly where the plan puts it) make it ~690 s of simulated drawing, ~26 s for the whole
# command on two cores.
name: baxter_sim
description: Rethink Baxter in a PyBullet simulation drawing with a felt-tip marker on a board (ink.png, camera.png).
backend:
  name: arm_sim
  params:
    # -- the same arm, board centre and limits as robots/baxter.yaml ---------------------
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
    pen_lift: 0.01              # m (robots/baxter.yaml, a board measured by hand, lifts 3 cm)
    approach_speed: 0.1         # m/s, straight onto the board and off it
    max_acceleration: [4.0, 4.0, 4.0, 4.0, 8.0, 8.0, 8.0]      # rad/s²
    max_jerk: [150.0, 150.0, 150.0, 150.0, 300.0, 300.0, 300.0]  # rad/s³
    control_rate: 100           # Hz
    lookahead: 0.05
    smoothing: 0.01
    max_joint_step: 0.2
    start_posture: [-1.01, -0.69, 0.56, 2.13, -1.50, -1.13, -0.17]
    # -- the simulation ----------------------------------------------------------------
    gui: false                  # true opens PyBullet's window (needs a display), real-time pace
    physics_substeps: 3         # 300 Hz physics
    position_gain: 1.0          # PyBullet's default gains lag ~10 mm; 1.0 tracks to ~0.1 mm
    velocity_gain: 1.0
    ink_reach: 0.001            # ink where the tip is within 1 mm of the board
    # ink_width: 0.0002         # the line the simulated pen actually leaves, if not pen.width (a pen the
                                # profile describes wrongly: what --feedback camera can notice)
    press_depth: 0.0005         # board surface 0.5 mm in front of the planned plane
    tip_stiffness: 4000.0       # felt tip, N/m: 0.5 mm press ≈ 2 N
    tip_damping: 90.0
    max_contact_force: 10.0     # N: larger forces are reported as warnings
    max_off_board: 0.03         # warn if the pen is off the board for > 3 % of the drawing
    frames: 0                   # > 0 writes animation.gif with that many frames
    # the camera (beside the right arm) is also what --feedback camera replans from
    camera: {eye: [0.05, -1.15, 0.62], target: [0.74, -0.66, 0.25], fov: 38, width: 640, height: 480}  # beside the right arm
canvas: {width: 0.25, height: 0.3}
pen: {width: 0.0015, speed: 0.2, lift_seconds: 0.5}   # 1.5 mm felt-tip marker at 0.2 m/s
# lift_seconds: what a hop takes beyond drawing its gap at pen speed, as the timing makes it
# (measured 0.4 s over a 2 cm gap, 0.5 s over 4–8 cm)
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
  double_integrator: {max_acceleration: 3.0}    # m/s²
  single_integrator: {}    # at pen.speed: what a stroke planner (classic, salient) is drawn with
controllers:
  eisac: {speed_margin: 1.0}   # soft speed limit = pen.speed itself
  # Aim at the tones half the time can lay, and where even that is short let the broad tones
  # fade before the features (flatten): with a line this coarse the eyes then stay dark. Both
  # trade the ink's ε for its features (chosen on the gallery: docs/photos.md, section 6).
  # Never draw a short pen-up gap through target lighter than tone 0.3: two eyes 1.5 cm apart on
  # a light face stay two eyes. Over darker target a gap up to 0.4 lift lengths (4 cm) is drawn
  # through, and strokes shorter than two pen widths are not worth a lift: that gives back the
  # lifts (docs/photos.md, section 9). Pen-up travel counts half in the time average, so the pen
  # moves on from what is done (section 7).
  cfec: {ink_budget: 0.5, flatten: 0.03, through_tone: 0.3, lift_gap: 0.4, min_stroke: 0.003, pen_up_weight: 0.5}
