# Every stage of semloc on SynthTown `small` (what `make demo` runs; ~15 min on 2 CPU cores):
#   semloc pipeline --config configs/pipeline/synthtown.yaml --out runs/demo
# `--quick` merges the `quick` section below (SynthTown `tiny`, CI-sized budgets).
# Training sections point at the ordinary `semloc fit` configs (paths relative to this
# file) and override only the budget; the pipeline sets data folders and log places.
data:
  synthtown: small          # a preset generated into <out>/data (or path: + format:)
  seed: 0
segmentation:
  source: source-city       # labelled source set, relative to the data folder (CamVid's stand-in)
  # Self-training as measured best (docs/training.md, "Self-training"): class-balanced
  # pixel labels (CBST) of the daytime traversals only, where the teacher's labels are
  # cleanest (the thesis also pseudo-labelled daytime traversals, Section 3.2), and a
  # student that starts from the teacher, trained with the `conditions` augmentation
  # (night, fog, rain, snow made synthetically). `selection: thesis` is the thesis's
  # image-level selection (configs/pipeline/ablations/thesis_selection.yaml).
  selection: class_balanced
  init_from_teacher: true
  query_traversals: [overcast, sunny, long-term, streetview]
  teacher:
    config: ../segmentation/synthtown_source.yaml
    overrides: {trainer: {max_epochs: 6}}
  retrain:
    config: ../segmentation/synthtown_retrain1.yaml
    overrides: {trainer: {max_epochs: 6}, data: {augment: conditions}}
netvlad:
  ld:
    config: ../netvlad/synthtown_rgb.yaml
    overrides: {trainer: {max_epochs: 2, limit_train_batches: 40}}
  sd:
    config: ../netvlad/synthtown_seg.yaml
    overrides: {trainer: {max_epochs: 2, limit_train_batches: 40}}
fusion:                     # Hybrid-VL_FL: semloc's weighted fusion (the thesis's FusionNet
  config: ../fusion/synthtown_weighted.yaml   # is ../fusion/synthtown.yaml; docs/pipeline.md)
  overrides: {trainer: {max_epochs: 4}}
keypoint:
  method: sift
  max_keypoints: 500
  ratio: 1.0                # no ratio test: on SynthTown's dense map it costs recall
hybrid:
  pairs:                    # name: [LD method, SD method], fused by Eq. 3.6 (W chosen on val)
    hybrid_dl: [ld_netvlad, sd_netvlad]
    hybrid_dl_keypoint: [ld_keypoint, sd_handcrafted]
    hybrid_dl_linear: {inputs: [ld_netvlad, sd_netvlad], rule: linear}   # semloc's addition
    hybrid_adaptive: {inputs: [ld_netvlad, sd_netvlad], rule: adaptive}  # a W per query
evaluation:
  radius_m: 25.0
  k: 10
  gallery_rows: 6
quick:                      # checks the wiring, not the numbers
  data: {synthtown: tiny}
  segmentation:
    teacher: {overrides: {trainer: {max_epochs: 2}, data: {batch_size: 4}}}
    retrain: {overrides: {trainer: {max_epochs: 3}, data: {batch_size: 4}}}
  netvlad:                  # tiny's training section is ~27 m long: negatives beyond 12 m
    ld: {overrides: {trainer: {max_epochs: 1, limit_train_batches: 8}, model: {init_args: {tns_m: 12.0}}}}
    sd: {overrides: {trainer: {max_epochs: 1, limit_train_batches: 8}, model: {init_args: {tns_m: 12.0}}}}
  fusion: {overrides: {trainer: {max_epochs: 2}, model: {init_args: {tns_m: 12.0}}}}
  evaluation: {gallery_rows: 3}
