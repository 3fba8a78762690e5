# Robotiq 2F-85 (maker's data sheet: 85 mm stroke, 22 mm wide pads). finger_thickness, finger_length and
# finger_depth are estimates of the fingertip pads' envelope: measure your own fingers.
defaults:
  - default
  - _self_

max_opening: 0.085
finger_width: 0.022
finger_thickness: 0.012
finger_length: 0.04
finger_depth: 0.02
