name: netvlad-sd-camvid
task: place_recognition
description: 'SD-VL for real photographs: the same ImageNet MobileNetV2 + NetVLAD
  on colour-coded deeplab-camvid segmentations; centroids from deeplab-camvid''s masks
  of CamVid''s train photographs. Give --segmenter deeplab-camvid (or the method deeplab-camvid+netvlad-sd-camvid)
  to evaluate it.'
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
    centroid_images: CamVid train, 367 photographs, masks by deeplab-camvid
    centroid_features: 7340
    features_per_image: 100
    seed: 0
    wall_s: 139.5
  hardware: 2 CPU cores
metrics:
  sped/recall@1: 0.0659
  sped/recall@5: 0.1483
  sped/recall@10: 0.1993
  sped/queries: 607
  corridor/recall@1: 0.1982
  corridor/recall@5: 0.4865
  corridor/recall@10: 0.6667
  corridor/queries: 111
weights:
  path: ../../../zoo/bundles/netvlad-sd-camvid
  format: semloc zoo bundle, float16 weights
sha256: 6b652624376c0ecc9af75d11aa70271999e6c72ee34bda9556d6a7f0b5833de3
size: 3928170
license: 'Apache-2.0 (code); MobileNetV2 ImageNet weights: torchvision''s BSD-3-Clause'
