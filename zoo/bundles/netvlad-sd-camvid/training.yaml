model:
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
data:
  image_size:
  - 120
  - 160
