# A GRBL 1.1 pen plotter with a servo pen lift (grbl-servo style: M3 S<n> lowers, M5 raises)
# on an A4 sheet, portrait, X to the right and Y away from you, origin at the front-left.
# Adjust pen_down's S value, the feeds and the acceleration ($120/$121) to your machine.
# Defaults: 0.4 mm pen, 0.45 m/s × 120 s ≈ 54 m of path on 19 × 27.7 cm, ink coverage ≈ 0.4.
name: plotter
description: GRBL servo pen plotter, A4 portrait (G-code + SVG)
backend:
  name: gcode
  params:
    dialect: grbl
    units: mm
    bed: {x: 210, y: 297}          # the A4 sheet the pen can reach
    origin: bottom-left
    x_axis: right
    y_axis: up
    margin: 10
    draw_feed: 4000                # mm/min
    travel_feed: 8000              # mm/min (G0 runs at GRBL's max rate; used for the estimate)
    acceleration: 1000             # mm/s²
    junction_deviation: 0.01       # mm, GRBL $11
    pen_up: ["M5"]
    pen_down: ["M3 S90"]
    pen_up_dwell: 0.15             # GRBL G4 P counts seconds
    pen_down_dwell: 0.15
    dwell_unit: s
    header: []
    footer: ["M2"]                 # program end; no return move, so the sheet stays clear
    comment: ";"
    max_deviation: 0.1             # mm
canvas: {width: 0.19, height: 0.277}   # metres: the sheet inside the margins, drawn 1:1
pen: {width: 0.0004, speed: 0.45, lift_seconds: 0.3, machine_speed: 0.0667}  # 0.4 mm fineliner; m/s of planned path (not the plotter's speed)
# lift_seconds: pen_up_dwell + pen_down_dwell; machine_speed: draw_feed (4000 mm/min). A lift costs
# the time the plotter draws 2 cm in, so the planner draws through shorter pen-up stretches.
draw:
  controller: cfec
  dynamics: single_integrator
  # 240 s of planned path (~108 m of line) at K = 80: on the 13-image gallery a dark photo needs
  # that much ink on A4 with a 0.4 mm pen, and the finer coefficients bring out faces (structure
  # mean / lowest: 120 s, K 50: 0.56 / 0.29; 240 s, K 50: 0.68 / 0.47; 240 s, K 80: 0.70 / 0.51;
  # docs/photos.md). The plot takes ~35 minutes; planning ~2 s.
  duration: 240
  dt: 0.002
  coefficients: 80
  sample: portrait
  contrast: auto
  detail: 2                 # sharpen small dark features (eyes, glasses, a mouth): docs/photos.md, section 5
  seed: 0
dynamics:
  double_integrator: {max_acceleration: 200.0}
  damped_spring: {max_acceleration: 200.0}
