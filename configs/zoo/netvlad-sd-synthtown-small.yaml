# Demo SD-VL model of the model zoo (card
# semloc/zoo/model_cards/netvlad-sd-synthtown-small.yaml): NetVLAD (K = 16) on MobileNetV2
# cut after stage5 (ImageNet init), fed colour-coded segmentations at 120x160: the demo
# segmenter's masks of SynthTown `small` (mask_dir, written by scripts/build_demo_zoo.py),
# which then adds a 256-d PCA (semloc pca) and exports it in
# half precision. Or by hand: semloc fit --config configs/zoo/netvlad-sd-synthtown-small.yaml
base: ../trainer/zoo_retrieval.yaml   # keeps only the best epoch by val/recall@5
trainer:
  max_epochs: 2
  log_every_n_steps: 10
  default_root_dir: runs/zoo-build/netvlad-sd-synthtown-small
  logger:
    init_args:
      save_dir: runs/zoo-build
      name: netvlad-sd-synthtown-small
model:
  class_path: semloc.tasks.place_recognition.PlaceRecognitionModule
  init_args:
    backbone: mobilenet_v2_stage5
    pretrained: imagenet
    trainable_from: stage3
    num_clusters: 16
    margin: 0.1
    lr: 0.001
    momentum: 0.9
    weight_decay: 0.001
    tns_m: 25.0
    positive_mode: gps_nearest
    positive_radius_m: 10.0
    n_negatives: 10
    cache_refresh: 1000
    # the training step this card's published bundle was built with (the thesis's loop,
    # before semloc's faster defaults): the recipe must reproduce the bundle
    refresh_each_epoch: false
    distinct_images: false
    skip_easy_tuples: false
    channels_last: false
    centroid_images: 300
data:
  root: runs/data/synthtown-small-seed0
  generate: small
  modality: segmentation
  mask_dir: runs/zoo-build/masks   # predicted by the demo segmenter (build_demo_zoo.py)
  image_size: [120, 160]
  batch_size: 4
  eval_batch_size: 64
