model:
  _class_path: semloc.tasks.segmentation.SegmentationModule
  encoder: mobilenet_v2
  encoder_weights: imagenet
  num_classes: 11
  lr: 0.001
  weight_decay: 0.0001
  optimizer: adamw
  momentum: 0.9
  lr_schedule: poly
  class_weights: null
  descriptor_grids:
  - 1
  - 2
  log_images: 4
  encoder_depth: 5
  decoder_channels: 256
  init_checkpoint: null
  output_stride: 16
  atrous_rates: auto
  channels_last: true
  _instantiator: lightning.pytorch.cli.instantiate_module
data:
  root: /work/shared/data/camvid
  format: camvid
  modality: rgb
  mask_dir: null
  image_size:
  - 256
  - 320
  batch_size: 8
  eval_batch_size: 16
  num_workers: auto
  query_traversals: null
  resplit: false
  split_gap_m: 25.0
  split_variant: 0
  augment: true
  generate: null
  generate_seed: 0
  train_on: labelled_images
  descriptor_stores: null
  train_queries_from:
  - train
  _instantiator: lightning.pytorch.cli.instantiate_module
