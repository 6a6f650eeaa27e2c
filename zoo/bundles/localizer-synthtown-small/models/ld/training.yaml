model:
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
  modality: rgb
  mask_dir: null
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
