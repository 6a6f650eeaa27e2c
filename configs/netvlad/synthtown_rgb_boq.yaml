# LD on SynthTown `small` with BoQ (2 blocks of 32 queries, 256 x 8 = 2,048-d): the
# place-classes recipe of synthtown_rgb_gem.yaml.
# semloc fit --config configs/netvlad/synthtown_rgb_boq.yaml
base: synthtown_rgb_gem.yaml
trainer:
  default_root_dir: runs/netvlad/synthtown_rgb_boq
  logger:
    init_args:
      name: synthtown_rgb_boq
model:
  init_args:
    aggregator: boq
    aggregator_args: {proj_channels: 256, num_queries: 32, num_layers: 2, row_dim: 8}
