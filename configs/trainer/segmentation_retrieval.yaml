# Segmentation retrained on a geo-referenced set (the weak-supervision manifests of
# Retrained-1/-2): as segmentation.yaml, best epoch by val/miou, plus val/recall@5
# (RetrievalValidation) where the val split has database + queries.
base: common.yaml
trainer:
  callbacks:
    - class_path: semloc.callbacks.RetrievalValidation   # val/recall@5 where the split has database + queries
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
