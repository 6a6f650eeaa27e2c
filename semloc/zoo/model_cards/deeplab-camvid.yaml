name: deeplab-camvid
task: segmentation
description: 'DeepLabV3+ (MobileNetV2 encoder, ImageNet init) for the 11 CamVid classes,
  trained on CamVid''s train split (real Cambridge street photographs) at 256x320:
  the zoo''s real-world segmenter.'
data:
  dataset: 'CamVid (SegNet copy: train 367 / val 101 / test 233 images, 360x480)'
  generate: 'not generated: place CamVid at $SEMLOC_SHARED_DATA/camvid'
training:
  config: configs/segmentation/camvid.yaml
  steps:
  - semloc fit --config configs/segmentation/camvid.yaml --trainer.max_epochs=30
  - semloc export --ckpt BEST.ckpt --dtype float16 --out BUNDLE
  builder: scripts/build_camvid_zoo.py
  epochs: 30
  wall_s: 3199
  hardware: 2 CPU cores
  recorded_metrics:
    val/iou/Bicyclist: 0.640178
    val/iou/Building: 0.875163
    val/iou/Car: 0.835143
    val/iou/Fence: 0.667545
    val/iou/Pavement: 0.869991
    val/iou/Pedestrian: 0.404238
    val/iou/Pole: 0.022879
    val/iou/Road: 0.963938
    val/iou/SignSymbol: 0.337194
    val/iou/Sky: 0.928988
    val/iou/Tree: 0.897843
    val/loss: 0.208107
    val/miou: 0.676645
    val/pixel_acc: 0.934734
  hyper_parameters:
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
metrics:
  test/miou: 0.57
  test/iou/Sky: 0.9
  test/iou/Building: 0.7693
  test/iou/Pole: 0.1266
  test/iou/Road: 0.9288
  test/iou/Pavement: 0.7582
  test/iou/Tree: 0.6919
  test/iou/SignSymbol: 0.3288
  test/iou/Fence: 0.2475
  test/iou/Car: 0.7853
  test/iou/Pedestrian: 0.3683
  test/iou/Bicyclist: 0.3648
  test/images: 233
  sped/recall@1: 0.0544
  sped/recall@5: 0.117
  sped/recall@10: 0.1598
  sped/queries: 607
  corridor/recall@1: 0.3604
  corridor/recall@5: 0.6216
  corridor/recall@10: 0.7658
  corridor/queries: 111
weights:
  path: ../../../zoo/bundles/deeplab-camvid
  format: semloc zoo bundle, float16 weights
sha256: a6beba72fe620ace8644e2789e0c4fd6a557d799048d4d042eabcb3520916860
size: 9034746
license: 'Apache-2.0 (code and weights); CamVid: its authors'' research terms'
