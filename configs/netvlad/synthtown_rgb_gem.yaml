# LD on SynthTown `small` with GeM pooling (320-d) trained by the multi-similarity loss on
# place classes (P places x K images a batch, cut along the route of the training section):
# the GSV-Cities recipe of MixVPR and BoQ, on the MobileNetV2 of synthtown_rgb.yaml.
# semloc fit --config configs/netvlad/synthtown_rgb_gem.yaml
# synthtown_rgb_mixvpr.yaml and synthtown_rgb_boq.yaml start from this file (the recipe).
base: synthtown_rgb.yaml          # backbone, optimiser, data; NetVLAD's own fields unused
trainer:
  max_epochs: 40                  # 3 batches of 8 x 4 images an epoch on `small`
  check_val_every_n_epoch: 5
  log_every_n_steps: 3
  default_root_dir: runs/netvlad/synthtown_rgb_gem
  logger:
    init_args:
      name: synthtown_rgb_gem
model:
  init_args:
    aggregator: gem
    aggregator_args: {}           # p = 3 learnt; output_dim: N adds a projection
    loss: multi_similarity
    lr: 0.01
data:
  train_on: places
  places_per_batch: 8
  images_per_place: 4
  place_radius_m: 3.0             # the images within 3 m along the route of a centre
  place_spacing_m: 9.0            # centres 9 m apart: 3 m of route unused between places
