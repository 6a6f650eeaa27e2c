# The benchmark run on SynthTown `default` (4,688 images; about 30 min on 2 CPU cores):
#   semloc pipeline --config configs/pipeline/synthtown_default.yaml --out runs/pipeline/synthtown_default
# Its report is committed as benchmarks/results/synthtown_default/.
# The demo's recipe (synthtown.yaml: CBST of the daytime traversals, a student from the
# teacher with the `conditions` augmentation) on the larger dataset, with larger budgets.
base: synthtown.yaml
data:
  synthtown: default
segmentation:
  teacher: {overrides: {trainer: {max_epochs: 8}}}
netvlad:
  ld: {overrides: {trainer: {max_epochs: 3, limit_train_batches: 100}}}
  sd: {overrides: {trainer: {max_epochs: 3, limit_train_batches: 100}}}
fusion:   # the compact FusionNet of Fig. 3.16, as the committed report measured it; the
  # demo's weighted fusion on `default`: ablations/fusion_weighted_default.yaml
  config: ../fusion/synthtown.yaml
  overrides: {trainer: {max_epochs: 10}}
