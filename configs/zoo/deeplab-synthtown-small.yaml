# Demo segmenter of the model zoo (card
# semloc/zoo/model_cards/deeplab-synthtown-small.yaml): a small DeepLabV3+ (MobileNetV2
# encoder cut after stage5, ImageNet init; 64 decoder channels; 0.6 M parameters) trained on
# the ground-truth labels of SynthTown `small`'s training split (every traversal of the main
# city). Built by scripts/build_demo_zoo.py, or
#   semloc fit --config configs/zoo/deeplab-synthtown-small.yaml
base: ../trainer/common.yaml   # seed, device, TensorBoard logger; callbacks below
trainer:
  max_epochs: 3
  log_every_n_steps: 10
  default_root_dir: runs/zoo-build/deeplab-synthtown-small
  logger:
    init_args:
      save_dir: runs/zoo-build
      name: deeplab-synthtown-small
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint   # best epoch by mIoU
      init_args:
        monitor: val/miou
        mode: max
        filename: best-{epoch:02d}
model:
  class_path: semloc.tasks.segmentation.SegmentationModule
  init_args:
    encoder: mobilenet_v2
    encoder_weights: imagenet
    encoder_depth: 4
    decoder_channels: 64
    num_classes: 11
    optimizer: adamw
    lr: 0.003
    weight_decay: 0.0001
    lr_schedule: poly
    log_images: 0
data:
  root: runs/data/synthtown-small-seed0
  generate: small
  train_on: labelled_images
  image_size: [120, 160]
  batch_size: 8
  eval_batch_size: 32
  augment: true
