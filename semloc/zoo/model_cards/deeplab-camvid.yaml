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
  - semloc fit --config configs/segmentation/camvid.yaml --trainer.max_epochs=20
  - semloc export --ckpt BEST.ckpt --dtype float16 --out BUNDLE
  builder: scripts/build_camvid_zoo.py
  epochs: 20
  wall_s: 1969
  hardware: 2 CPU cores
  recorded_metrics:
    val/iou/Bicyclist: 0.577173
    val/iou/Building: 0.857022
    val/iou/Car: 0.750024
    val/iou/Fence: 0.616711
    val/iou/Pavement: 0.862738
    val/iou/Pedestrian: 0.346237
    val/iou/Pole: 0.018065
    val/iou/Road: 0.960236
    val/iou/SignSymbol: 0.233544
    val/iou/Sky: 0.920616
    val/iou/Tree: 0.886052
    val/loss: 0.223639
    val/miou: 0.638947
    val/pixel_acc: 0.92488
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
    num_workers: 0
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
  test/miou: 0.5475
  test/iou/Sky: 0.899
  test/iou/Building: 0.7586
  test/iou/Pole: 0.0916
  test/iou/Road: 0.9264
  test/iou/Pavement: 0.7648
  test/iou/Tree: 0.6937
  test/iou/SignSymbol: 0.2674
  test/iou/Fence: 0.2462
  test/iou/Car: 0.7612
  test/iou/Pedestrian: 0.3368
  test/iou/Bicyclist: 0.2771
  test/images: 233
  sped/recall@1: 0.0725
  sped/recall@5: 0.1269
  sped/recall@10: 0.1713
  sped/queries: 607
  corridor/recall@1: 0.1712
  corridor/recall@5: 0.4144
  corridor/recall@10: 0.6126
  corridor/queries: 111
weights:
  path: ../../../zoo/bundles/deeplab-camvid
  format: semloc zoo bundle, float16 weights
sha256: fbe04852d68f6cf548966d1bf2eb8b4fe96eaea690665897edcb7400573a86b7
size: 9034740
license: 'Apache-2.0 (code and weights); CamVid: its authors'' research terms'
