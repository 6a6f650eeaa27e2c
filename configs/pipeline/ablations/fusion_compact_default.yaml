# The compact FusionNet of Fig. 3.16, 10 epochs, on the stores of the two-round self-
# training run (cbst_source_two_rounds.yaml): the baseline of fusion_weighted_default.yaml.
#   semloc pipeline --config configs/pipeline/ablations/fusion_compact_default.yaml \
#       --out runs/pipeline/ablations/fusion_compact_default
base: cbst_source_two_rounds.yaml
fusion:
  overrides: {trainer: {max_epochs: 10}}
