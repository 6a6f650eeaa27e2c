# Hybrid-VL_FL with semi-hard negatives: at each step only the mined negatives the
# network already places farther than the positive enter Eq. 3.4 (FaceNet's selection),
# against the compact FusionNet's collapse to a constant output with every mined
# negative (docs/pipeline.md, "Ablations"). The demo config otherwise.
#   semloc pipeline --config configs/pipeline/ablations/fusion_semi_hard.yaml \
#       --out runs/pipeline/ablations/fusion_semi_hard
base: ../synthtown.yaml
fusion:
  overrides: {model: {init_args: {negatives: semi_hard}}}
