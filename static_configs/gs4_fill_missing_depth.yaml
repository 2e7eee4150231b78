# GS4 with far Gaussians where the sensor measured no depth (windows, sky, beyond its range):
# the rendered map has no holes there, at a cost in reconstruction accuracy, since these
# Gaussians are not surfaces (README, Gaussian Prediction Model, "Cells without depth").
base: base.yaml
predictor:
  missing_depth: far
  far_depth_m: 8.0
