# An ideal pen on an 18 × 20 cm sheet: the planned path is the drawing.
# Defaults give ink coverage ≈ 0.6 (path length × pen width ÷ area), what a portrait needs.
name: canvas
description: Ideal pen on paper (no robot); the planned pen path is the drawing.
backend:
  name: canvas
canvas: {width: 0.18, height: 0.20}   # metres
pen: {width: 0.00025}                 # 0.25 mm fineliner
draw:
  controller: cfec
  dynamics: single_integrator
  duration: 120
  dt: 0.002
  coefficients: 50
  sample: portrait
  contrast: auto
  seed: 0
dynamics:
  single_integrator: {pen_speed: 0.75}     # m/s
  double_integrator: {max_acceleration: 200.0}    # m/s²; turn radius v²/a ≈ 3 mm
  damped_spring: {max_acceleration: 200.0}
controllers:
  cfec: {pen_speed: 0.75}   # second order: the speed the pen settles at, m/s
  pto: {pen_speed: 0.75}   # initial sweep at the cfec pen speed: ink coverage ≈ 0.3 in 60 s
  eisac: {speed_limit: 0.9}   # m/s, soft: ink coverage ≈ 0.4 on N in 60 s, ≈ 0.65 on the portrait in 120 s
