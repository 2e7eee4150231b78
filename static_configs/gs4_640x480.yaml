base: base.yaml
data:
  width: 640
  height: 480
# At 640x480 the final optimisation is one run of 8 x optimiser.iterations steps instead of 4 runs
# of 1 x: on validation seeds 900010 / 11 / 12 (30 frames, 5 iterations) 31.73 / 33.24 / 36.06 dB,
# against 31.71 / 32.96 / 35.82 with one run of 4 x and 31.71 / 32.74 / 35.57 with 4 runs of 1 x
# (README, "Final optimisation runs").
final_optimise_runs: 1
final_optimise_length: 8
