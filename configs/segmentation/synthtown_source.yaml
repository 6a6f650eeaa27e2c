# Teacher on the SynthTown source city, SynthTown's stand-in for CamVid (thesis
# Section 3.2: "Pretrained DeepLabv3+"): other facades, another camera pitch.
# The source city is written with the main set, e.g. by
#   semloc data synthtown --preset small --out runs/data/synthtown-small-seed0
# semloc fit --config configs/segmentation/synthtown_source.yaml
base: ../trainer/segmentation.yaml   # best epoch by val/miou, last.ckpt
trainer:
  max_epochs: 30
  log_every_n_steps: 10
  default_root_dir: runs/segmentation/synthtown_source
  logger:
    init_args:
      save_dir: runs/segmentation
      name: synthtown_source
model:
  class_path: semloc.tasks.segmentation.SegmentationModule
  init_args:
    encoder: mobilenet_v2       # thesis: resnet18 (its ImageNet weights come from the HF Hub)
    encoder_weights: imagenet
    num_classes: 11
    atrous_rates: auto          # ASPP rates follow the input size (smp's 12/24/36 read padding at 120x160)
    channels_last: true         # faster CPU steps (benchmarks/results/segmentation.json, step_configs)
    optimizer: adamw
    lr: 0.001
    weight_decay: 0.0001
    lr_schedule: poly
    log_images: 4
data:
  root: runs/data/synthtown-small-seed0/source-city
  train_on: labelled_images
  image_size: [120, 160]
  batch_size: 8
  eval_batch_size: 32
  augment: true
