name: netvlad-ld-imagenet
task: place_recognition
description: 'LD-VL for real photographs without triplet training: MobileNetV2 (ImageNet
  weights, cut after its last inverted residual) + NetVLAD (64 clusters) whose centroids
  are k-means of local features of CamVid''s train photographs.'
data:
  dataset: CamVid train photographs (centroids only); scored on VPR-Bench SPED (607
    queries) and Corridor (111)
  generate: 'not generated: place CamVid and the VPR-Bench sets under $SEMLOC_SHARED_DATA'
training:
  steps:
  - 'no triplet training: NetVLAD centroids by k-means, then export'
  builder: scripts/build_real_zoo.py
  recipe:
    backbone: mobilenet_v2
    pretrained: imagenet
    num_clusters: 64
    image_size:
    - 120
    - 160
    centroid_images: CamVid train, 367 photographs
    centroid_features: 7340
    features_per_image: 100
    seed: 0
    wall_s: 30.3
  hardware: 2 CPU cores
metrics:
  sped/recall@1: 0.2735
  sped/recall@5: 0.4168
  sped/recall@10: 0.4992
  sped/queries: 607
  corridor/recall@1: 0.6937
  corridor/recall@5: 0.9279
  corridor/recall@10: 0.964
  corridor/queries: 111
weights:
  path: ../../../zoo/bundles/netvlad-ld-imagenet
  format: semloc zoo bundle, float16 weights
sha256: 3817d15837db1506553b01ea3e1647d8385cef1380da09e90497c3ff56967f51
size: 3928138
license: 'Apache-2.0 (code); MobileNetV2 ImageNet weights: torchvision''s BSD-3-Clause'
