# Hybrid-VL_FL with semi-hard negatives: at each step only the mined negatives the
# network already places farther than the positive enter Eq. 3.4 (FaceNet's selection),
# against the compact FusionNet's collapse to a constant output with every mined
# negative (docs/pipeline.md, "Ablations"). The demo config otherwise, with the compact
# FusionNet it had when this was measured.
#   semloc pipeline --config configs/pipeline/ablations/fusion_semi_hard.yaml \
#       --out runs/pipeline/ablations/fusion_semi_hard
base: ../synthtown.yaml
fusion:   # the compact FusionNet (the demo's own fusion is the weighted one)
  config: ../../fusion/synthtown.yaml
  overrides: {model: {init_args: {negatives: semi_hard}}}
