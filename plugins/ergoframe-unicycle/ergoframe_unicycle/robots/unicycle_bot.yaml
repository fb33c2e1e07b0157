# A small differential-drive drawing robot on an A4 sheet: it can only drive forward and turn.
# Tuned for E-iSAC on the letter sample (measured: tests/test_example_plugin.py and the
# package README). What makes the N readable is a thin pen over a long path, not the
# controller's knobs: the cart's loops always cross the N's notches a little (≈ 2–4 % of
# the time), and a marker saturates every crossing. A 0.3 mm fineliner over 12 minutes
# (62 m of path) keeps the ink coverage at ≈ 0.3 while ε converges further, so strokes read
# dark and notches light (notch/letter ink 0.17–0.20 over seeds 0–2, against 0.29–0.39 with
# the former 1.8 mm marker over 120 s). dt 0.02 s, a 0.02 s prediction step and a 0.1 s
# horizon keep the planning near 7 s; speed, turn rate, K, R, γ, horizon and the default
# control changed the notch ink by no more than seed-to-seed noise (see the README).
name: unicycle_bot
description: Forward-only differential-drive pen carrier on A4 (example third-party plugin)
backend: {name: canvas}
canvas: {width: 0.21, height: 0.297}
pen: {width: 0.0003, speed: 0.1}   # a 0.3 mm fineliner at the cart's 0.1 m/s: ink coverage ≈ 0.3 over ~62 m of path
draw:
  controller: eisac
  dynamics: unicycle
  duration: 720
  dt: 0.02
  coefficients: 40
  sample: letter
dynamics:
  unicycle: {max_turn_rate: 8.0, heading: 1.5708}   # forward speed limit: pen.speed
controllers:
  eisac:
    # Rolling by default: at rest the heading does not move the pen, so no action would turn it.
    default_control: [0.1, 0.0]
    horizon: 0.1
    sampling_period: 0.1
    prediction_step: 0.02
    action_duration: 0.05
