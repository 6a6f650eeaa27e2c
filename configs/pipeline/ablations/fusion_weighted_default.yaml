# Hybrid-VL_FL on SynthTown `default` with semloc's WeightedFusionNet, 10 epochs (as the
# default benchmark trains its fusion network), on the stores of the two-round self-
# training run (cbst_source_two_rounds.yaml): every stage before `fusion` is that run's.
# Its twin fusion_compact_default.yaml trains the compact FusionNet on the same stores.
#   semloc pipeline --config configs/pipeline/ablations/fusion_weighted_default.yaml \
#       --out runs/pipeline/ablations/fusion_weighted_default
base: cbst_source_two_rounds.yaml
fusion:
  config: ../../fusion/synthtown_weighted.yaml
  overrides:
    trainer: {max_epochs: 10}
