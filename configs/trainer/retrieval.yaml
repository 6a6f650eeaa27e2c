# Place recognition and fusion (configs/netvlad/, configs/fusion/): Recall@N on the val
# queries every epoch (RetrievalValidation, 25 m radius), best epoch by val/recall@5,
# last.ckpt every epoch to resume, learning rate and epoch time logged.
base: common.yaml
trainer:
  callbacks:
    - class_path: semloc.callbacks.RetrievalValidation
      init_args:
        radius_m: 25.0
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
