# LD-VL (NetVLAD on RGB), thesis settings (Sections 3.4, 4.3-4.4): AlexNet cropped at conv5 (16K-d), K=64,
# trainable from conv2, SGD lr 1e-4 / momentum 0.9 / weight decay 1e-3, margin 0.1,
# 15 epochs, 4 tuples per batch (query, nearest-GPS positive, 10 hard negatives),
# TNS 25.0 m, cache recomputed every 1000 queries; best epoch by Recall@5.
# Needs the dataset (root) and torchvision's AlexNet ImageNet file
# ($TORCH_HOME/hub/checkpoints/alexnet-owt-7be5be79.pth); a GPU is advisable.
base: ../trainer/retrieval.yaml   # Recall@N validation, best epoch by val/recall@5, last.ckpt
trainer:
  max_epochs: 15
  log_every_n_steps: 50
  default_root_dir: runs/netvlad/robotcar_seasons_rgb
  logger:
    init_args:
      save_dir: runs/netvlad
      name: robotcar_seasons_rgb
model:
  class_path: semloc.tasks.place_recognition.PlaceRecognitionModule
  init_args:
    backbone: alexnet
    pretrained: imagenet
    trainable_from: conv2
    num_clusters: 64
    margin: 0.1
    lr: 0.0001
    momentum: 0.9
    weight_decay: 0.001
    tns_m: 25.0
    positive_mode: gps_nearest
    positive_radius_m: 10.0
    n_negatives: 10
    cache_refresh: 1000
    centroids_cache: runs/netvlad/robotcar_seasons_rgb/centroids.pt
    centroid_images: 500
    centroid_features_per_image: 100
data:
  root: /data/RobotCar-Seasons
  format: robotcar-seasons
  modality: rgb
  image_size: [240, 320]
  batch_size: 4
  eval_batch_size: 32
  num_workers: auto  # semloc.data.loading: none on 2 cores, half the cores above
  query_traversals: [overcast-winter]
  resplit: true
  split_gap_m: 25.0
  split_variant: 0
