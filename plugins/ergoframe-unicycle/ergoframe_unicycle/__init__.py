"""An example third-party ergoframe plugin package: a small drawing robot that can only drive
forward and turn (a differential-drive cart carrying a pen between its wheels)."""
