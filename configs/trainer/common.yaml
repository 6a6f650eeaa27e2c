# What every semloc fit shares (configs/README.md): seed 0, one device of whatever kind
# is present (accelerator: auto), no sanity validation steps, TensorBoard logs.
# A fit config adds its own budget (max_epochs, log_every_n_steps), default_root_dir
# and the logger's place, e.g.
#   trainer:
#     logger:
#       init_args: {save_dir: runs/netvlad, name: synthtown_rgb}
# The callbacks come from the shared file that names this one as its base.
seed_everything: 0
trainer:
  accelerator: auto
  devices: 1
  num_sanity_val_steps: 0
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
