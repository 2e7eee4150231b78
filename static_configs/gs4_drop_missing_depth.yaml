# GS4 with holes where the sensor measured no depth (the default fills them with far Gaussians,
# see base.yaml): nothing is put where depth is missing, so the rendered map shows the background
# there (README, Gaussian Prediction Model, "Cells without depth").
base: base.yaml
predictor:
  missing_depth: drop
