# GS4 defaults: 320x240 on a 2-core CPU, stage 2, Open3D tracking, 1 optimisation iteration.
# Every key is optional here; the full list with defaults is what `gs4 run` writes as config.yaml.
device: cpu
num_threads: 2
stage: 2
mapper: gs4
# The Gaussian Refinement Network is off by default: the shipped refiner does not yet raise
# the PSNR on every held-out sequence. Turn it on with --refine or refine: true.
refine: false
semantics: true
# When the sequence ends, final_optimise_passes passes of the optimisation over every stored
# keyframe and the last frame, the least recently optimised first, in runs over groups of
# final_optimise_views_per_step of them (0: optimiser.views_per_step) of final_optimise_steps
# steps each, at any optimiser.iterations.
final_optimise_passes: 4
final_optimise_steps: 1
final_optimise_views_per_step: 0
predictor:
  kind: learned
  checkpoint: ""
  # Cells without valid depth (windows, glass, beyond the sensor's range) become Gaussians of
  # their colour 8 m along the ray instead of holes: real frames have many such cells, and a
  # hole renders as background. They are flagged as not measured (left out of the
  # reconstruction metrics). `drop` keeps the holes (static_configs/gs4_drop_missing_depth.yaml).
  missing_depth: far
refiner:
  checkpoint: ""
tracker:
  kind: open3d        # RGB-D odometry with keyframes, loop closure and a pose graph; gt: the dataset's poses
optimiser:
  iterations: 1
  top_k: 6            # keyframes per run (plus the current frame) ...
  history_frames: 3    # ... of which these are the ones optimised least recently (see OptimiserConfig)
  # A step renders 5 of a run's views (up to top_k + 1 = 7), cycling through them in a random
  # order: about 30 % less work per full run; at 5 iterations each view gets 3-4 steps (0: every
  # view at every step).
  views_per_step: 5
data:
  width: 320
  height: 240
eval:
  every: 5
