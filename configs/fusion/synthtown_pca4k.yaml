# Ablation of Figs. 4.15-4.16 (thesis Section 4.6): Hybrid-VL_FL on a 4K input instead
# of 32K, compact FusionNet (conv 4@16, pool 20/10, conv 8@8, FC 512, FC 256).
# The stores must hold PCA-reduced descriptors: the thesis reduces the fused input to
# 4K, here each method is reduced to 2048 with `semloc pca` BEFORE extraction, so that
# [SD 2K ‖ LD 2K] is 4096-d (use --dim 4096 per method for an 8K input instead):
#   semloc pca --ckpt <sd best.ckpt> --dim 2048 --out runs/fusion/sd_pca2k.ckpt
#   semloc pca --ckpt <ld best.ckpt> --dim 2048 --out runs/fusion/ld_pca2k.ckpt
#   semloc extract --ckpt runs/fusion/sd_pca2k.ckpt --data runs/data/synthtown-small-seed0 --out runs/stores/synthtown_pca4k/sd
#   semloc extract --ckpt runs/fusion/ld_pca2k.ckpt --data runs/data/synthtown-small-seed0 --out runs/stores/synthtown_pca4k/ld
#   semloc fit --config configs/fusion/synthtown_pca4k.yaml
# Compare with configs/fusion/synthtown.yaml (full-size stores); the thesis finds the
# 4K input worse on both Top-1 recall@D and Recall@N. Training queries: train only.
base: ../trainer/retrieval.yaml   # Recall@N validation, best epoch by val/recall@5, last.ckpt
trainer:
  max_epochs: 15
  log_every_n_steps: 10
  default_root_dir: runs/fusion/synthtown_pca4k
  logger:
    init_args:
      save_dir: runs/fusion
      name: synthtown_pca4k
model:
  class_path: semloc.tasks.fusion.FusionModule
  init_args:
    variant: compact
    margin: 0.1
    lr: 0.002                     # 0.01 collapses the compact net (constant output)
    momentum: 0.9
    weight_decay: 0.001
    tns_m: 25.0
    positive_radius_m: 10.0
    n_negatives: 10
data:
  root: runs/data/synthtown-small-seed0
  generate: small
  modality: descriptors
  descriptor_stores: [runs/stores/synthtown_pca4k/sd, runs/stores/synthtown_pca4k/ld]
  train_queries_from: [train]
  batch_size: 10
  eval_batch_size: 256
