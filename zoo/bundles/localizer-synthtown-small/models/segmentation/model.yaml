format: semloc-zoo-model/1
name: deeplab-synthtown-small
task: segmentation
class: SegmentationNet
architecture:
  encoder: mobilenet_v2
  num_classes: 11
  encoder_depth: 4
  decoder_channels: 64
input:
  modality: rgb
  image_size:
  - 120
  - 160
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
  parameters: 612155
  sha256: bd6b2de8be59f2517320ebc247e46919baf107ff14d66a4f8b3c75fcc6d1f946
source:
  checkpoint: best-epoch=02.ckpt
  checkpoint_sha256: 2cac35ace56a10459d5638f9a5c61c24a4af702d0a440fd61f414ca4e5a11a2f
  lightning_class: semloc.tasks.segmentation.SegmentationModule
  epoch: 2
  global_step: 159
created_with: semloc 0.1.0
