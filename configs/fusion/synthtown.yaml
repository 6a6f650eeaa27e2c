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
seed_everything: 0
trainer:
  accelerator: auto
  devices: 1
  max_epochs: 15
  log_every_n_steps: 10
  num_sanity_val_steps: 0
  default_root_dir: runs/fusion/synthtown
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args:
      save_dir: runs/fusion
      name: synthtown
  callbacks:
    - class_path: semloc.callbacks.RetrievalValidation
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint   # best epoch by recall@5
      init_args:
        monitor: val/recall@5
        mode: max
        filename: best-{epoch:02d}
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint   # last.ckpt every epoch, to resume
      init_args:
        filename: last
        enable_version_counter: false
    - class_path: lightning.pytorch.callbacks.LearningRateMonitor
    - class_path: semloc.callbacks.EpochTimer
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
