model:
  _class_path: semloc.tasks.segmentation.SegmentationModule
  encoder: mobilenet_v2
  encoder_weights: imagenet
  num_classes: 11
  lr: 0.003
  weight_decay: 0.0001
  optimizer: adamw
  momentum: 0.9
  lr_schedule: poly
  class_weights: null
  descriptor_grids:
  - 1
  - 2
  log_images: 0
  encoder_depth: 4
  decoder_channels: 64
  _instantiator: lightning.pytorch.cli.instantiate_module
data:
  root: runs/data/synthtown-small-seed0
  format: null
  modality: rgb
  mask_dir: null
  image_size:
  - 120
  - 160
  batch_size: 8
  eval_batch_size: 32
  num_workers: 0
  query_traversals: null
  resplit: false
  split_gap_m: 25.0
  split_variant: 0
  augment: true
  generate: small
  generate_seed: 0
  train_on: labelled_images
  descriptor_stores: null
  train_queries_from:
  - train
  _instantiator: lightning.pytorch.cli.instantiate_module
