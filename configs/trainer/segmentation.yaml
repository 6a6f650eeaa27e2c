# Segmentation on a labelled set without geo-referenced queries (CamVid, SynthTown's
# source city): best epoch by val/miou, last.ckpt every epoch to resume, learning rate
# and epoch time logged.
base: common.yaml
trainer:
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint   # best epoch by mIoU
      init_args:
        monitor: val/miou
        mode: max
        filename: best-{epoch:02d}
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint   # last.ckpt every epoch, to resume
      init_args:
        filename: last
        enable_version_counter: false
    - class_path: lightning.pytorch.callbacks.LearningRateMonitor
    - class_path: semloc.callbacks.EpochTimer
