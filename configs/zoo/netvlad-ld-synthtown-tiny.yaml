# The cheapest zoo model (card semloc/zoo/model_cards/netvlad-ld-synthtown-tiny.yaml), kept
# so that a test can rebuild it from this config in seconds and check the recalls of its
# card (tests/test_zoo.py): NetVLAD (K = 8) on MobileNetV2 cut after stage5 (ImageNet init),
# RGB at 72x96, 8 tuples of SynthTown `tiny` (seed 0, generated when missing). tiny's route
# is ~150 m: guard gap and TNS 10 m, positives within 5 m.
#   semloc fit --config configs/zoo/netvlad-ld-synthtown-tiny.yaml
base: ../trainer/zoo_retrieval.yaml   # keeps only the best epoch by val/recall@5
trainer:
  accelerator: cpu
  max_epochs: 1
  limit_train_batches: 2        # a tiny budget: 8 training tuples
  log_every_n_steps: 1
  deterministic: true
  enable_progress_bar: false
  enable_model_summary: false
  default_root_dir: runs/zoo-build/netvlad-ld-synthtown-tiny
  logger:
    init_args:
      save_dir: runs/zoo-build
      name: netvlad-ld-synthtown-tiny
model:
  class_path: semloc.tasks.place_recognition.PlaceRecognitionModule
  init_args:
    backbone: mobilenet_v2_stage5
    pretrained: imagenet
    trainable_from: stage3
    num_clusters: 8
    margin: 0.1
    lr: 0.001
    momentum: 0.9
    weight_decay: 0.001
    tns_m: 10.0
    positive_mode: gps_nearest
    positive_radius_m: 5.0
    n_negatives: 5
    cache_refresh: 1000
    # the training step this card's published bundle was built with (the thesis's loop,
    # before semloc's faster defaults): the recipe must reproduce the bundle
    refresh_each_epoch: false
    distinct_images: false
    skip_easy_tuples: false
    channels_last: false
    centroid_images: 50
data:
  root: runs/data/synthtown-tiny-seed0
  generate: tiny
  modality: rgb
  image_size: [72, 96]
  split_gap_m: 10.0
  batch_size: 4
  eval_batch_size: 64
