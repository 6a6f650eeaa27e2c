name: netvlad-sd-synthtown-small
task: place_recognition
description: 'SD-VL: the same NetVLAD on colour-coded segmentations by deeplab-synthtown-small
  (trained on those predicted masks), PCA-whitened to 256-d.'
data:
  dataset: SynthTown (procedural, embedded), seed 0; geographic splits
  generate: semloc data synthtown --preset small --seed 0 --out runs/data/synthtown-small-seed0
training:
  config: configs/zoo/netvlad-sd-synthtown-small.yaml
  steps:
  - semloc fit --config configs/zoo/netvlad-sd-synthtown-small.yaml
  - semloc pca --ckpt BEST.ckpt --dim 256 --out PCA.ckpt
  - semloc export --ckpt PCA.ckpt --dtype float16 --out BUNDLE
  builder: scripts/build_demo_zoo.py
  recorded_metrics: {}
  hyper_parameters:
    backbone: mobilenet_v2_stage5
    pretrained: null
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
    candidate_pool: null
    centroids_cache: null
    centroid_images: 300
    centroid_features_per_image: 100
    allow_uninitialised: false
    seed: 0
    pca_dim: 256
    pca_whiten: true
  data:
    root: runs/data/synthtown-small-seed0
    format: null
    modality: segmentation
    mask_dir: runs/zoo-build/masks
    image_size:
    - 120
    - 160
    batch_size: 4
    eval_batch_size: 64
    num_workers: 0
    query_traversals: null
    resplit: false
    split_gap_m: 25.0
    split_variant: 0
    augment: false
    generate: small
    generate_seed: 0
    train_on: tuples
    descriptor_stores: null
    train_queries_from:
    - train
    _instantiator: lightning.pytorch.cli.instantiate_module
metrics:
  val/recall@1: 0.906977
  val/recall@5: 0.982558
  val/recall@10: 0.991279
  val/top1_recall@25m: 0.906977
  test/recall@1: 0.962366
  test/recall@5: 0.989247
  test/recall@10: 0.994624
  test/top1_recall@25m: 0.962366
weights:
  path: ../../../zoo/bundles/localizer-synthtown-small/models/sd
  format: semloc zoo bundle, float16 weights
sha256: abc28df490fd34e6bda8a534832162fd1562e623b23bb2d714dcd425f9e7129b
size: 2008502
license: Apache-2.0 (code and weights; SynthTown data is generated)
