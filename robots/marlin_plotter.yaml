# A Marlin 2 machine (e.g. a bed-slinger printer with a pen holder) that lifts the pen on Z.
# 220 × 220 mm bed, origin at the front-left, X right, Y away from you. Home (G28) and set
# the pen height so Z0 touches the paper before you run the file; it does not home itself.
# Marlin's G4 P counts milliseconds. Defaults give ink coverage ≈ 0.45 on 18 × 20 cm.
name: marlin_plotter
description: Marlin pen plotter with a Z-axis pen, 220 × 220 mm bed (G-code + SVG)
backend:
  name: gcode
  params:
    dialect: marlin
    units: mm
    bed: {x: 220, y: 220}
    origin: bottom-left
    x_axis: right
    y_axis: up
    margin: 10
    draw_feed: 3000                # mm/min
    travel_feed: 6000              # mm/min (Marlin runs G0 at the F given on the line)
    acceleration: 500              # mm/s² (M201/M204)
    junction_deviation: 0.013      # mm, Marlin's default
    pen_up: ["G0 Z3 F1200"]
    pen_down: ["G1 Z0 F600"]
    pen_up_dwell: 50               # Marlin G4 P counts milliseconds
    pen_down_dwell: 50
    dwell_unit: ms
    pen_move_seconds: 0.3          # the 3 mm Z moves themselves
    header: []
    footer: ["M84"]                # motors off
    comment: ";"
    max_deviation: 0.1
canvas: {width: 0.18, height: 0.20}   # metres; fitted 1:1 inside the margins
pen: {width: 0.0004, speed: 0.34, lift_seconds: 0.4, machine_speed: 0.05}    # m/s of planned path
# lift_seconds: the two 50 ms dwells + the 0.3 s of Z moves; machine_speed: draw_feed (3000 mm/min)
draw:
  controller: cfec
  dynamics: single_integrator
  duration: 120
  dt: 0.002
  coefficients: 50
  sample: portrait
  contrast: auto
  detail: 2                 # sharpen small dark features (eyes, glasses, a mouth): docs/photos.md, section 5
  seed: 0
dynamics:
  double_integrator: {max_acceleration: 200.0}
  damped_spring: {max_acceleration: 200.0}
