# Hybrid-VL_FL, thesis settings (Sections 3.5.2, 4.5): the Triplet Loss NN of Fig. 3.16
# (conv 5@200, max pool 20/10, conv 10@30, dropout 0.4, FC 12000, FC 1024; Glorot
# init; ~400 M learnables, fc_1 alone 387 M: a GPU with >= 8 GB is needed) on the
# Overcast-Winter traversal. Input per image: [SD 16K ‖ LD 16K] = 32768-d, SD of
# SD-VL_Learnt (configs/netvlad/robotcar_seasons_seg.yaml, AlexNet, 16K) and LD of
# LD-VL_NetVLAD with VGG16 (32K) reduced to 16K by PCA before extraction:
#   semloc pca --ckpt <ld vgg16 best.ckpt> --dim 16384 --out runs/fusion/ld_pca16k.ckpt
#   semloc extract --ckpt <sd best.ckpt> --data /data/RobotCar-Seasons --out runs/stores/robotcar_seasons/sd
#   semloc extract --ckpt runs/fusion/ld_pca16k.ckpt --data /data/RobotCar-Seasons --out runs/stores/robotcar_seasons/ld_pca16k
#   semloc fit --config configs/fusion/robotcar_seasons.yaml
# Section 3.5.2 list: SGD lr 0.01, momentum 0.99, weight decay 0.9 (as printed; a
# decay that strong shrinks the weights fast and may need lowering), margin 0.2,
# 15 epochs, 10 tuples per batch, TNS 25 m. Tuples mined once, offline, on the
# concatenated descriptors, for the train AND val queries (the thesis enriches the
# small training set so): val/recall@5 then no longer measures generalisation, so
# the "best" checkpoint is optimistic; report the test split.
base: ../trainer/retrieval.yaml   # Recall@N validation, best epoch by val/recall@5, last.ckpt
trainer:
  max_epochs: 15
  log_every_n_steps: 10
  default_root_dir: runs/fusion/robotcar_seasons
  logger:
    init_args:
      save_dir: runs/fusion
      name: robotcar_seasons
model:
  class_path: semloc.tasks.fusion.FusionModule
  init_args:
    variant: thesis
    margin: 0.2
    lr: 0.01
    momentum: 0.99
    weight_decay: 0.9
    tns_m: 25.0
    positive_radius_m: 10.0
    n_negatives: 10
data:
  root: /data/RobotCar-Seasons
  format: robotcar-seasons
  modality: descriptors
  descriptor_stores: [runs/stores/robotcar_seasons/sd, runs/stores/robotcar_seasons/ld_pca16k]
  train_queries_from: [train, val]
  batch_size: 10
  eval_batch_size: 64
  query_traversals: [overcast-winter]
  resplit: true
  split_gap_m: 25.0
  split_variant: 0
