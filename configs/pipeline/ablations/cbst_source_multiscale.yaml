# Self-training variant (issue 10 §3): the CBST + source recipe (cbst_with_source.yaml) with
# multi-scale pseudo labels: the teacher labels each daytime image at 1x and 1.5x its input
# size and the class probabilities are averaged before the class-balanced selection
# (multi-scale testing, as DeepLabV3+ is evaluated). Everything else as cbst_with_source.
#   semloc pipeline --config configs/pipeline/ablations/cbst_source_multiscale.yaml \
#       --out runs/pipeline/ablations/cbst_source_multiscale
base: cbst_with_source.yaml
segmentation:
  label_scales: [1.0, 1.5]
