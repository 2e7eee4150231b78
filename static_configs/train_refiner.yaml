# gs4 train refiner --config static_configs/train_refiner.yaml
# The Gaussian Refinement Network on built-in synthetic scenes (training seeds only:
# 0 .. num_scenes - 1, validation on the next val_scenes seeds; held-out seeds >= 1_000_000
# are never used). Progressive schedule: windows of 2 -> 4 -> 8 frames.
predictor_checkpoint: checkpoints/predictor_dense.pt  # the predictor the shipped refiner was trained with
                                                     # (checkpoints/predictor.pt is it plus the semantic branch)
seed_start: 0
num_scenes: 12
val_scenes: 2
room: random
frames_per_scene: 40
noise: true
width: 320
height: 240
supervision_downsample: 2
stages: [2]
schedule: [2, 4, 8]
phase_steps: [100, 150, 200]
frame_gap_max: 3
past_views: 2
lr: 0.0005
weight_decay: 0.0001
grad_clip: 1.0
opacity_reg: 0.01
log_every: 10
val_every: 50
checkpoint_every: 10
out_dir: runs/refiner
device: cpu
threads: 2
seed: 0
refiner:
  feature_dim: 64
  dim: 64
  heads: 4
  layers: 2
  knn: 16
loss:
  rgb_l1: 1.0
  rgb_mse: 0.0
  ssim: 0.2
  depth_l1: 1.0
  semantic_ce: 0.1
