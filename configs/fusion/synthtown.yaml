# Hybrid-VL_FL (thesis Section 3.5.2, Fig. 3.16) on SynthTown `small`, compact FusionNet
# (same 11-layer structure, CPU-sized: conv 4@16, pool 20/10, conv 8@8, FC 512, FC 256).
# Input: per image [SD ‖ LD], the stores written by `semloc extract` from the trained
# SD-VL and LD-VL checkpoints (configs/netvlad/synthtown_seg.yaml, synthtown_rgb.yaml):
#   semloc extract --ckpt <sd best.ckpt> --data runs/data/synthtown-small-seed0 --out runs/stores/synthtown/sd
#   semloc extract --ckpt <ld best.ckpt> --data runs/data/synthtown-small-seed0 --out runs/stores/synthtown/ld
#   semloc fit --config configs/fusion/synthtown.yaml
# Tuples (nearest-GPS positive, 10 hard negatives beyond TNS) are mined once, offline,
# on the raw concatenated descriptors. Training queries: train only here, so that the
# val split stays independent for checkpoint selection by val/recall@5 (the thesis
# also trains on the val queries: configs/fusion/robotcar_seasons.yaml).
base: ../trainer/retrieval.yaml   # Recall@N validation, best epoch by val/recall@5, last.ckpt
trainer:
  max_epochs: 15
  log_every_n_steps: 10
  default_root_dir: runs/fusion/synthtown
  logger:
    init_args:
      save_dir: runs/fusion
      name: synthtown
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
  descriptor_stores: [runs/stores/synthtown/sd, runs/stores/synthtown/ld]
  train_queries_from: [train]
  batch_size: 10
  eval_batch_size: 256
