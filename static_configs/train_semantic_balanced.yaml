# Class-balanced fine-tuning of the predictor's semantic branch
# (gs4 train predictor --config static_configs/train_semantic_balanced.yaml).
# Starts from the output of static_configs/train_semantic.yaml (dense model + the semantic
# branch; session 9 shipped that file as checkpoints/predictor.pt, and this run started from
# it) and trains only the branch again, with the segmentation
# CE weighted per class by its training-pixel frequency ** -0.5 (loss.class_balance), so the
# rare furniture classes weigh more. Synthetic training scenes only (never the held-out seeds
# >= 1_000_000, never icl_livingroom1_micro).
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
init_checkpoint: runs/train_semantic/predictor.pt   # the branch continues from its trained weights
data:
  cache_dir: .cache/predictor_scenes
  first_seed: 1
  num_scenes: 400         # seeds 1-400: the 200 of train_semantic.yaml and 200 more
  val_first_seed: 900000
  val_scenes: 6
  frames_per_scene: 40
  width: 320
  height: 240
  spec_extra: noise=1
  min_scenes: 0           # the shipped run used 200: it started with the 200 cached scenes while a
                          # second process rendered the rest (as --prepare-only does), which joined as they came (rescan_every)
  rescan_every: 50
  augment: true           # mirror + colour jitter
  views: 1                # nothing is rendered: only the input frame and its labels are used
  min_offset: 3
  max_offset: 15
loss:
  token_seg: 1.0
  class_balance: 0.5      # class weight = pixel frequency ** -0.5 (clipped to 10x the median either way; mean 1 over pixels)
curriculum:               # as train_semantic.yaml, shorter: mostly half size, once at full size
  - {steps: 900, width: 320, height: 240}
  - {steps: 100, width: 320, height: 240, semantic_scale: 1.0}
  - {steps: 500, width: 320, height: 240}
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
out_dir: runs/train_semantic_balanced
log_every: 10
val_every: 300
ckpt_every_s: 180
render_backend: auto
