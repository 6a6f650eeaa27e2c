# The place-recognition demo models of the model zoo (configs/zoo/netvlad-*): only the
# best epoch by val/recall@5 is kept (it is what scripts/build_demo_zoo.py exports), no
# last.ckpt, no learning-rate or time logs; RetrievalValidation draws no gallery grid.
base: common.yaml
trainer:
  callbacks:
    - class_path: semloc.callbacks.RetrievalValidation
      init_args:
        grid_queries: 0
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint   # best epoch by recall@5
      init_args:
        monitor: val/recall@5
        mode: max
        filename: best-{epoch:02d}
