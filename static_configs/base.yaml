# GS4 defaults: 320x240 on a 2-core CPU, stage 2, Open3D tracking, 1 optimisation iteration.
# Every key is optional here; the full list with defaults is what `gs4 run` writes as config.yaml.
device: cpu
num_threads: 2
stage: 2
mapper: gs4
# The Gaussian Refinement Network is off by default: with the shipped checkpoints it lowered
# PSNR over prediction only on 60-frame sequences (validation scene synthetic seed 900010:
# 27.26 -> 26.57 dB; benchmarks/mapping.py). Turn it on with --refine or refine: true.
refine: false
prune: true
semantics: true
optimise_on_keyframes: true
predictor:
  kind: learned
  checkpoint: ""
refiner:
  checkpoint: ""
tracker:
  kind: open3d
optimiser:
  iterations: 1
  top_k: 4
data:
  width: 320
  height: 240
eval:
  every: 5
