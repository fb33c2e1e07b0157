# An ideal pen on an 18 × 20 cm sheet: the planned path is the drawing.
# Defaults give ink coverage ≈ 0.6 (path length × pen width ÷ area), what a portrait needs.
# The pen speed is stated once, in pen.speed: it is the single integrator's bound on |u|, the
# speed CFEC (second order) settles at and PTO's initial sweep runs at; E-iSAC's soft speed
# limit is speed_margin (default 1.2) × pen.speed = 0.9 m/s.
name: canvas
description: Ideal pen on paper (no robot); the planned pen path is the drawing.
backend:
  name: canvas
canvas: {width: 0.18, height: 0.20}   # metres
pen: {width: 0.00025, speed: 0.75}    # 0.25 mm fineliner at 0.75 m/s; an ideal pen lifts for free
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
  double_integrator: {max_acceleration: 200.0}    # m/s²; turn radius v²/a ≈ 3 mm
  damped_spring: {max_acceleration: 200.0}
# controllers: none needs a setting of its own here. At pen.speed, PTO's sweep gives ink
# coverage ≈ 0.3 in 60 s; E-iSAC ≈ 0.4 on N in 60 s, ≈ 0.65 on the portrait in 120 s.
