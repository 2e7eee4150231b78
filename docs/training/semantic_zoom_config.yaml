model:
  backbone:
    arch: efficientnet-lite0
    pretrained: wheel
    pretrained_path: ''
    encoder_blocks: 11
    extra_channels: 160
    decoder_dim: 64
    freeze_stem: true
    decoder_min_level: 2
    depth_geometry: true
  feature_dim: 64
  attn_layers: 2
  attn_heads: 4
  window: 8
  class_names:
  - wall
  - floor
  - cabinet
  - bed
  - chair
  - sofa
  - table
  - door
  - window
  - bookshelf
  - picture
  - counter
  - desk
  - curtain
  - refrigerator
  - shower curtain
  - toilet
  - sink
  - bathtub
  - otherfurniture
  stages:
  - 2
  - 3
  - 4
  radius_factor: 0.7
  init_opacity: 0.9
  max_offset: 1.0
  max_depth_delta: 0.25
  subdivide: 2
  semantic_branch: true
inference:
  semantic_scale: 0.5
  semantic_width: 160
  semantic_from_stage2:
  - 3
  class_logit_bias: []
  min_class_fraction: 0.01
  missing_depth: drop
  far_depth_m: 8.0
data:
  cache_dir: .cache/predictor_scenes
  first_seed: 1
  num_scenes: 400
  val_first_seed: 900000
  val_scenes: 6
  frames_per_scene: 40
  width: 320
  height: 240
  spec_extra: noise=1,real_sensor=1,threads=1
  min_scenes: 0
  rescan_every: 50
  augment: true
  roll_deg: 30.0
  zoom_max: 1.5
  views: 1
  min_offset: 3
  max_offset: 15
loss:
  rgb_mse: 10.0
  ssim: 0.0
  depth_l1: 1.0
  semantic_ce: 0.1
  token_seg: 1.0
  class_balance: 0.5
curriculum:
- steps: 1400
  width: 320
  height: 240
  semantic_scale: 0.0
- steps: 200
  width: 320
  height: 240
  semantic_scale: 1.0
- steps: 400
  width: 320
  height: 240
  semantic_scale: 0.0
batch_size: 8
lr: 0.0003
backbone_lr_scale: 0.3
weight_decay: 0.0001
grad_clip: 1.0
freeze_bn: true
decay_fraction: 0.4
warmup_steps: 50
device: cpu
threads: 2
seed: 0
out_dir: runs/train_semantic_zoom
log_every: 10
val_every: 500
ckpt_every_s: 180.0
render_backend: auto
init_checkpoint: checkpoints/predictor.pt
train_part: semantic_branch
