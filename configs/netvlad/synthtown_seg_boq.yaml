# SD on SynthTown `small`: synthtown_rgb_boq.yaml on colour-coded ground-truth masks.
# semloc fit --config configs/netvlad/synthtown_seg_boq.yaml
base: synthtown_rgb_boq.yaml
trainer:
  default_root_dir: runs/netvlad/synthtown_seg_boq
  logger:
    init_args:
      name: synthtown_seg_boq
data:
  modality: segmentation   # add mask_dir: <predicted masks> to use a segmenter's output
