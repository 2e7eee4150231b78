# The fifth of the runs behind checkpoints/predictor.pt: train_semantic_real_400.yaml's
# recipe continued from its branch with every training view rolled about its optical axis by up
# to 30 degrees (the synthetic camera paths roll by a few degrees; hand-held cameras by tens):
#   gs4 train predictor --config static_configs/train_semantic_roll.yaml \
#       --set init_checkpoint=runs/train_semantic_real_400/predictor.pt
# init_checkpoint is required: the predictor.pt that a train_semantic_real_400.yaml run exported.
base: train_semantic_real_400.yaml
data:
  roll_deg: 30.0
out_dir: runs/train_semantic_roll
