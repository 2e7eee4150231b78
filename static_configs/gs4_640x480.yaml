base: base.yaml
data:
  width: 640
  height: 480
# At 640x480 the final optimisation is one run of 4 x optimiser.iterations steps instead of 4 runs:
# on validation seeds 900010 / 11 / 12 (30 frames, 5 iterations) 31.71 / 32.96 / 35.82 dB against
# 31.71 / 32.74 / 35.57 (README, "Final optimisation runs").
final_optimise_runs: 1
final_optimise_length: 4
