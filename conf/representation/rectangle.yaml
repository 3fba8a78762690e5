# GG-CNN's representation: q = 1 on the central third of each rectangle (the GGR-off ablation).
_target_: effgrasp.representation.RectangleEncoder
max_width_px: 150.0
