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
    wall_s: 40.1
  hardware: 2 CPU cores
metrics:
  sped/recall@1: 0.0461
  sped/recall@5: 0.0988
  sped/recall@10: 0.1532
  sped/queries: 607
  corridor/recall@1: 0.1261
  corridor/recall@5: 0.4054
  corridor/recall@10: 0.5946
  corridor/queries: 111
weights:
  path: ../../../zoo/bundles/netvlad-sd-camvid
  format: semloc zoo bundle, float16 weights
sha256: f9def3d7264dd93c77fcb530c75e34febc320d8275194f59af1af44224e87cc4
size: 3928169
license: 'Apache-2.0 (code); MobileNetV2 ImageNet weights: torchvision''s BSD-3-Clause'
