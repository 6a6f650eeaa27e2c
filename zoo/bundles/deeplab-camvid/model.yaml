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
  sha256: f75cfa1bd59af716fa65010d98ae0d923ec3bc0ca41fd8f3f7331b7baf152fdb
source:
  checkpoint: best-epoch=19.ckpt
  checkpoint_sha256: 75c65821c9014e083c55f15deabcc279a064407013f44566313da822a9a0d0d5
  lightning_class: semloc.tasks.segmentation.SegmentationModule
  epoch: 19
  global_step: 900
created_with: semloc 0.1.0
