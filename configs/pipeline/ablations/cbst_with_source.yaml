# Self-training variant (issue 10 §3): the default recipe's daytime CBST labels joined by
# the labelled source city (horizon moved to the target's: thesis Retrained-2), as CBST
# itself trains (Zou et al. 2018: source cross-entropy + target pseudo labels), so the
# student keeps the teacher's true labels while it adapts. Everything else as the default.
#   semloc pipeline --config configs/pipeline/ablations/cbst_with_source.yaml \
#       --out runs/pipeline/ablations/cbst_with_source
# Fusion trains one epoch (hybrid_fl is not what this run measures).
base: ../synthtown_default.yaml
segmentation:
  horizon_adjusted_source: true
fusion:
  overrides: {trainer: {max_epochs: 1}}
