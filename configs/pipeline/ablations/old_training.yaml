# Ablation (issue 10 §5): the default segmentation recipe (daytime CBST) with the NetVLAD
# training step of the earlier default run: a negative cache refreshed every 1000
# queries, duplicate images computed again, zero-loss tuples trained, contiguous memory.
# Against the default run it tells the training step's share of the SD gain.
#   semloc pipeline --config configs/pipeline/ablations/old_training.yaml \
#       --out runs/pipeline/ablations/old_training
# Fusion trains one epoch (hybrid_fl is not what this run measures).
base: ../synthtown_default.yaml
netvlad:
  ld: {overrides: {model: {init_args: &old_step {distinct_images: false, skip_easy_tuples: false, refresh_each_epoch: false, channels_last: false}}}}
  sd: {overrides: {model: {init_args: *old_step}}}
fusion:
  overrides: {trainer: {max_epochs: 1}}
