# Ablation (issue 10 §5): the segmentation recipe of the earlier default run (the thesis's
# image-level selection, 100 images per traversal, every traversal pseudo-labelled, the
# student from ImageNet with the colour jitter) with the current NetVLAD training step.
# Against the default run it tells the segmentation recipe's share of the SD gain.
#   semloc pipeline --config configs/pipeline/ablations/thesis_selection.yaml \
#       --out runs/pipeline/ablations/thesis_selection
# Fusion trains one epoch (hybrid_fl is not what this run measures).
base: ../synthtown_default.yaml
segmentation:
  selection: thesis
  per_traversal: 100
  init_from_teacher: false
  query_traversals: null
  retrain: {overrides: {data: {augment: true}}}   # the colour jitter
fusion:
  overrides: {trainer: {max_epochs: 1}}
