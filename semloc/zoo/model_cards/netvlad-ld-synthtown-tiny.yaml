name: netvlad-ld-synthtown-tiny
task: place_recognition
description: 'LD-VL: NetVLAD (K = 8) on MobileNetV2 cut after stage5, RGB 72x96, one
  epoch on SynthTown `tiny`: the cheapest model, which tests rebuild from this card''s
  config.'
data:
  dataset: SynthTown (procedural, embedded), seed 0; geographic splits
  generate: semloc data synthtown --preset tiny --seed 0 --out runs/data/synthtown-tiny-seed0
training:
  config: configs/zoo/netvlad-ld-synthtown-tiny.yaml
  steps:
  - semloc fit --config configs/zoo/netvlad-ld-synthtown-tiny.yaml
  - semloc export --ckpt BEST.ckpt --dtype float16 --out BUNDLE
  builder: scripts/build_demo_zoo.py
  recorded_metrics:
    val/recall@1: 1.0
    val/recall@5: 1.0
    val/recall@5/dusk: 1.0
    val/recall@5/long-term: 1.0
    val/recall@5/night: 1.0
    val/recall@5/overcast: 1.0
    val/recall@5/rain: 1.0
    val/recall@5/snow: 1.0
    val/recall@5/streetview: 1.0
    val/recall@5/sunny: 1.0
    val/recall@5/winter: 1.0
    val/top1_recall@25m: 1.0
  hyper_parameters:
    _class_path: semloc.tasks.place_recognition.PlaceRecognitionModule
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
    candidate_pool: null
    centroids_cache: null
    centroid_images: 50
    centroid_features_per_image: 100
    allow_uninitialised: false
    seed: 0
    pca_dim: null
    pca_whiten: true
    _instantiator: lightning.pytorch.cli.instantiate_module
  data:
    root: runs/data/synthtown-tiny-seed0
    format: null
    modality: rgb
    mask_dir: null
    image_size:
    - 72
    - 96
    batch_size: 4
    eval_batch_size: 64
    num_workers: 0
    query_traversals: null
    resplit: false
    split_gap_m: 10.0
    split_variant: 0
    augment: false
    generate: tiny
    generate_seed: 0
    train_on: tuples
    descriptor_stores: null
    train_queries_from:
    - train
    _instantiator: lightning.pytorch.cli.instantiate_module
metrics:
  val/recall@1: 1.0
  val/recall@5: 1.0
  val/top1_recall@25m: 1.0
  test/recall@1: 0.970588
  test/recall@5: 1.0
  test/recall@10: 1.0
  test/top1_recall@25m: 0.970588
weights:
  path: ../../../zoo/bundles/netvlad-ld-synthtown-tiny
  format: semloc zoo bundle, float16 weights
sha256: 7b4a910fe95a6250b755d2554a625330f0bd17b92978daf520ece21d8db25a05
size: 1211949
license: Apache-2.0 (code and weights; SynthTown data is generated)
