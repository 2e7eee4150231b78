# The sixth and last of the runs behind checkpoints/predictor.pt: train_semantic_roll.yaml's
# recipe continued from its branch with every training view also zoomed by a focal-length
# factor of up to 1.5 (things larger in the image, as in the close-ups of a hand-held camera):
#   gs4 train predictor --config static_configs/train_semantic_zoom.yaml \
#       --set init_checkpoint=runs/train_semantic_roll/predictor.pt
# init_checkpoint is required: the predictor.pt that a train_semantic_roll.yaml run exported.
base: train_semantic_roll.yaml
data:
  zoom_max: 1.5
out_dir: runs/train_semantic_zoom
