# SD on SynthTown `small`: synthtown_rgb_gem.yaml on colour-coded ground-truth masks.
# semloc fit --config configs/netvlad/synthtown_seg_gem.yaml
base: synthtown_rgb_gem.yaml
trainer:
  default_root_dir: runs/netvlad/synthtown_seg_gem
  logger:
    init_args:
      name: synthtown_seg_gem
data:
  modality: segmentation   # add mask_dir: <predicted masks> to use a segmenter's output
