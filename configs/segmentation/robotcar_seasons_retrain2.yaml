# "DeepLabV3+ Retrained-2" (thesis Section 3.2): Retrained-1's set plus the 701 CamVid
# images, horizon-adjusted to RobotCar's camera (1725 images in the thesis).
# The weak-supervision step (semloc/weak) writes runs/weak/robotcar_seasons/retrain2: a manifest.csv
# GeoImageTable whose label_path are pseudo labels and CamVid ground truth.
# semloc fit --config configs/segmentation/robotcar_seasons_retrain2.yaml
base: ../trainer/segmentation_retrieval.yaml   # best epoch by val/miou, last.ckpt, + val/recall@N
trainer:
  max_epochs: 40
  log_every_n_steps: 10
  default_root_dir: runs/segmentation/robotcar_seasons_retrain2
  logger:
    init_args:
      save_dir: runs/segmentation
      name: robotcar_seasons_retrain2
model:
  class_path: semloc.tasks.segmentation.SegmentationModule
  init_args:
    encoder: mobilenet_v2       # thesis: resnet18 (its ImageNet weights come from the HF Hub)
    encoder_weights: imagenet   # thesis: retrained models start from ImageNet, not the teacher
    num_classes: 11
    atrous_rates: auto          # ASPP rates follow the input size (smp's 12/24/36 read padding at 120x160)
    channels_last: true         # faster CPU steps (benchmarks/results/segmentation.json, step_configs)
    optimizer: adamw
    lr: 0.001
    weight_decay: 0.0001
    lr_schedule: poly
    log_images: 4
data:
  root: runs/weak/robotcar_seasons/retrain2
  train_on: labelled_images
  image_size: [240, 320]
  batch_size: 8
  eval_batch_size: 32
  augment: true
