# LD on SynthTown `small` with MixVPR (256 channels x 4 rows = 1,024-d): the place-classes
# recipe of synthtown_rgb_gem.yaml. MobileNetV2 at 120 x 160 gives a 4 x 5 map.
# semloc fit --config configs/netvlad/synthtown_rgb_mixvpr.yaml
base: synthtown_rgb_gem.yaml
trainer:
  default_root_dir: runs/netvlad/synthtown_rgb_mixvpr
  logger:
    init_args:
      name: synthtown_rgb_mixvpr
model:
  init_args:
    aggregator: mixvpr
    aggregator_args: {grid: [4, 5], out_channels: 256, out_rows: 4, mix_depth: 4, mlp_ratio: 1.0}
