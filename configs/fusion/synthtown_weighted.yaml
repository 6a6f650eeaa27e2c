# Hybrid-VL_FL with semloc's WeightedFusionNet (semloc.models.weighted_fusion) on
# SynthTown `small`: the stores and tuples of synthtown.yaml, but instead of the compact
# FusionNet of Fig. 3.16, one learnt weight per dimension of [SD ‖ LD], starting at their
# equal-weight concatenation (the linear fusion of squared distances over the whole map),
# stepped by AdamW (one step size for every weight, whatever its gradient's scale).
#   semloc fit --config configs/fusion/synthtown_weighted.yaml
base: synthtown.yaml
trainer:
  default_root_dir: runs/fusion/synthtown_weighted
  logger:
    init_args:
      name: synthtown_weighted
model:
  class_path: semloc.tasks.fusion.FusionModule
  init_args:
    variant: weighted
    optimizer: adamw
    lr: 0.01
