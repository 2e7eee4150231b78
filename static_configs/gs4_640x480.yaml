base: base.yaml
data:
  width: 640
  height: 480
# At 640x480 the final optimisation is one run of 8 x optimiser.iterations steps, each rendering 3 of
# its views (cycling through them), instead of 4 runs of 1 x over all views. On validation seeds
# 900010 / 11 / 12 (30 frames, 5 iterations), PSNR in dB (README, "Final optimisation runs"):
#   4 runs of 1 x, all views          31.71 / 32.74 / 35.57
#   1 run of 4 x, all views           31.71 / 32.96 / 35.82
#   1 run of 8 x, all views           31.73 / 33.24 / 36.06  (up to 7 views x 40 steps: too slow on ICL)
#   1 run of 8 x, 3 views per step    31.75 / 33.11 / 35.97  (120 view renders; 4 runs of 1 x over 7 views: 140)
final_optimise_runs: 1
final_optimise_length: 8
final_optimise_views_per_step: 3
