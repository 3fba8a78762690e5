# Franka Emika Hand (maker's data: 80 mm stroke, fingers about 18 mm wide). finger_thickness, finger_length and
# finger_depth are estimates of the standard fingertips' envelope: measure your own fingers.
defaults:
  - default
  - _self_

max_opening: 0.08
finger_width: 0.018
finger_thickness: 0.008
finger_length: 0.045
finger_depth: 0.015
