# The fourth of the runs behind checkpoints/predictor.pt: train_semantic_real.yaml's
# branch trained on, at a lower learning rate, on twice its scenes (seeds 1-400 with the
# real-sensor effects):
#   gs4 train predictor --config static_configs/train_semantic_real_400.yaml \
#       --set init_checkpoint=runs/train_semantic_real/predictor.pt
# init_checkpoint is required: the predictor.pt that a train_semantic_real.yaml run exported.
base: train_semantic_real.yaml
data:
  num_scenes: 400            # seeds 1-400, rendered into the cache on first use
curriculum:
  - {steps: 1400, width: 320, height: 240}
  - {steps: 200, width: 320, height: 240, semantic_scale: 1.0}
  - {steps: 400, width: 320, height: 240}
lr: 0.0003
val_every: 500
out_dir: runs/train_semantic_real_400
