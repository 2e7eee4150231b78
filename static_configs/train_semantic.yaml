# Training of the predictor's semantic branch (gs4 train predictor --config static_configs/train_semantic.yaml).
# Starts from the shipped dense predictor (static_configs/train_predictor_dense.yaml): the branch
# (its own backbone, token projections, attention and class head, run on the frame at half
# size) starts as a copy of that model's semantic path, and only the branch trains, with the
# per-cell segmentation CE on the full-size cell grid; geometry, colour and features stay the
# dense model's exactly. Synthetic training scenes only (never the held-out seeds >= 1_000_000,
# never icl_livingroom1_micro).
model:                     # the dense model's architecture and decoding settings, plus the branch
  backbone:
    arch: efficientnet-lite0
    pretrained: wheel        # replaced by init_checkpoint's weights
    encoder_blocks: 11
    freeze_stem: true        # the stem + stride-4 blocks stay the pretrained ones in the branch too
    decoder_min_level: 2
    extra_channels: 160
    decoder_dim: 64
    depth_geometry: true
  feature_dim: 64
  attn_layers: 2
  attn_heads: 4
  window: 8
  stages: [2, 3, 4]
  radius_factor: 0.7
  init_opacity: 0.9
  subdivide: 2
  semantic_scale: 0.5
  semantic_width: 160    # inference: the branch's pass at 160 px wide whatever the frame size (what it trains on)
  semantic_branch: true
train_part: semantic_branch
init_checkpoint: checkpoints/predictor_dense.pt
data:
  cache_dir: .cache/predictor_scenes
  first_seed: 1
  num_scenes: 200         # seeds 1-200: the dense run's 96 and 104 more (rendered into the cache on first use)
  val_first_seed: 900000
  val_scenes: 3
  frames_per_scene: 40
  width: 320
  height: 240
  spec_extra: noise=1
  min_scenes: 0
  rescan_every: 50
  augment: true           # mirror + colour jitter
  views: 1                # nothing is rendered: only the input frame and its labels are used
  min_offset: 3
  max_offset: 15
loss:
  token_seg: 1.0
curriculum:               # full-size frames; the branch mostly sees them at half size (what 320x240
                          # inference shows it), in between at full size (what 640x480 inference shows it)
  - {steps: 1200, width: 320, height: 240}
  - {steps: 150, width: 320, height: 240, semantic_scale: 1.0}
  - {steps: 1200, width: 320, height: 240}
  - {steps: 150, width: 320, height: 240, semantic_scale: 1.0}
  - {steps: 600, width: 320, height: 240}
batch_size: 8
lr: 0.0005
backbone_lr_scale: 0.3
weight_decay: 0.0001
grad_clip: 1.0
freeze_bn: true
decay_fraction: 0.4
warmup_steps: 50
device: cpu
threads: 2
seed: 0
out_dir: runs/train_semantic
log_every: 10
val_every: 400
ckpt_every_s: 180
render_backend: auto
