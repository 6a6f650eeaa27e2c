# The benchmark run on SynthTown `default` (4,688 images; about 30 min on 2 CPU cores):
#   semloc pipeline --config configs/pipeline/synthtown_default.yaml --out runs/pipeline/synthtown_default
# Its report is committed as benchmarks/results/synthtown_default/.
#
# Self-training as measured best on SynthTown `small` (docs/training.md, "Self-training"):
# class-balanced pixel labels (CBST) of the daytime traversals only — the thesis also
# pseudo-labelled the daytime traversals (Section 3.2): chosen by their names, where
# the teacher's labels are cleanest — a student that starts from the teacher and is
# trained with the `conditions` augmentation (night, fog, rain, snow made synthetically).
base: synthtown.yaml
data:
  synthtown: default
segmentation:
  selection: class_balanced
  init_from_teacher: true
  query_traversals: [overcast, sunny, long-term, streetview]
  teacher: {overrides: {trainer: {max_epochs: 8}}}
  retrain: {overrides: {trainer: {max_epochs: 6}, data: {augment: conditions}}}
netvlad:
  ld: {overrides: {trainer: {max_epochs: 3, limit_train_batches: 100}}}
  sd: {overrides: {trainer: {max_epochs: 3, limit_train_batches: 100}}}
fusion:
  overrides: {trainer: {max_epochs: 10}}
