# A small differential-drive drawing robot on an A4 sheet: it can only drive forward and turn.
# Tuned for E-iSAC on the letter sample (measured: tests/test_example_plugin.py and the
# package README). A slow cart with a wide turn (radius v/ω = 12.5 mm) and a marker-wide
# pen: faster or more agile carts cut across the N's notches more often.
name: unicycle_bot
description: Forward-only differential-drive pen carrier on A4 (example third-party plugin)
backend: {name: canvas}
canvas: {width: 0.21, height: 0.297}
pen: {width: 0.0018}            # a 1.8 mm marker: ink coverage ≈ 0.3 over ~10.5 m of path
draw:
  controller: eisac
  dynamics: unicycle
  duration: 120
  dt: 0.01
  coefficients: 40
  sample: letter
dynamics:
  unicycle: {max_speed: 0.1, max_turn_rate: 8.0, heading: 1.5708}
controllers:
  eisac:
    # Rolling by default: at rest the heading does not move the pen, so no action would turn it.
    default_control: [0.1, 0.0]
    horizon: 0.2
    sampling_period: 0.05
    prediction_step: 0.01
    action_duration: 0.05
