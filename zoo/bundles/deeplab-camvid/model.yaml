format: semloc-zoo-model/1
name: deeplab-camvid
task: segmentation
class: SegmentationNet
architecture:
  encoder: mobilenet_v2
  num_classes: 11
  encoder_depth: 5
  decoder_channels: 256
  output_stride: 16
  atrous_rates: auto
input:
  modality: rgb
  image_size:
  - 256
  - 320
  resize: bilinear
  value_range:
  - 0.0
  - 1.0
  normalisation:
    mean:
    - 0.485
    - 0.456
    - 0.406
    std:
    - 0.229
    - 0.224
    - 0.225
    applied: inside the network
descriptor:
  kind: class_ratio_pyramid
  grids:
  - 1
  - 2
  dim: 55
pca: null
weights:
  file: weights.safetensors
  dtype: float16
  parameters: 4381083
  sha256: 963d8b336d90c98cb2d7a96e6443cf8eae3a4f6155ca349291b8fe4af7f9ffa0
source:
  checkpoint: best-epoch=29.ckpt
  checkpoint_sha256: 465b26d93df146a1dafcd53e9aed112f11800e7e8237b151beebc596973c5537
  lightning_class: semloc.tasks.segmentation.SegmentationModule
  epoch: 29
  global_step: 1350
created_with: semloc 0.1.0
