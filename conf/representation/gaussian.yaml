# The paper's Gaussian-based grasp representation (GGR).
_target_: effgrasp.representation.GaussianEncoder
T: 16
sigma: pixels
max_width_px: 150.0
