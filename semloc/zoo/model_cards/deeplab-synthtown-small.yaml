name: deeplab-synthtown-small
task: segmentation
description: 'DeepLabV3+ (MobileNetV2 encoder cut after stage5, ImageNet init, 64
  decoder channels) for the 11 CamVid classes, trained on SynthTown `small` ground-truth
  labels (training split, every traversal): the segmenter of the demo localizer.'
data:
  dataset: SynthTown (procedural, embedded), seed 0; geographic splits
  generate: semloc data synthtown --preset small --seed 0 --out runs/data/synthtown-small-seed0
training:
  config: configs/zoo/deeplab-synthtown-small.yaml
  steps:
  - semloc fit --config configs/zoo/deeplab-synthtown-small.yaml
  - semloc export --ckpt BEST.ckpt --dtype float16 --out BUNDLE
  builder: scripts/build_demo_zoo.py
  recorded_metrics:
    val/iou/Bicyclist: 0.0
    val/iou/Building: 0.83495
    val/iou/Car: 0.686046
    val/iou/Fence: 0.0
    val/iou/Pavement: 0.519161
    val/iou/Pedestrian: 0.0
    val/iou/Pole: 2.6e-05
    val/iou/Road: 0.956796
    val/iou/SignSymbol: 0.0
    val/iou/Sky: 0.926203
    val/iou/Tree: 0.435475
    val/loss: 0.259253
    val/miou: 0.396242
    val/pixel_acc: 0.92123
  hyper_parameters:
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
metrics:
  val/iou/Bicyclist: 0.0
  val/iou/Building: 0.83495
  val/iou/Car: 0.686046
  val/iou/Fence: 0.0
  val/iou/Pavement: 0.519161
  val/iou/Pedestrian: 0.0
  val/iou/Pole: 2.6e-05
  val/iou/Road: 0.956796
  val/iou/SignSymbol: 0.0
  val/iou/Sky: 0.926203
  val/iou/Tree: 0.435475
  val/loss: 0.259253
  val/miou: 0.396242
  val/pixel_acc: 0.92123
weights:
  path: ../../../zoo/bundles/localizer-synthtown-small/models/segmentation
  format: semloc zoo bundle, float16 weights
sha256: 759ea6644e1e517a1750f53adc57605521a67bcd390107cc7670d1387b307ae9
size: 1361608
license: Apache-2.0 (code and weights; SynthTown data is generated)
