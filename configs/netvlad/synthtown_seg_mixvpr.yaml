# SD on SynthTown `small`: synthtown_rgb_mixvpr.yaml on colour-coded ground-truth masks.
# semloc fit --config configs/netvlad/synthtown_seg_mixvpr.yaml
base: synthtown_rgb_mixvpr.yaml
trainer:
  default_root_dir: runs/netvlad/synthtown_seg_mixvpr
  logger:
    init_args:
      name: synthtown_seg_mixvpr
data:
  modality: segmentation   # add mask_dir: <predicted masks> to use a segmenter's output
