# The per-scene optimisation baseline (SplaTAM style) on the same renderer and tracker.
base: base.yaml
mapper: baseline
baseline:
  iterations: 10
  pixel_stride: 1
