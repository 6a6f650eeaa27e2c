# The benchmark run on SynthTown `default` (4,688 images; about an hour on 2 CPU cores):
#   semloc pipeline --config configs/pipeline/synthtown_default.yaml --out runs/pipeline/synthtown_default
# Its report is committed as benchmarks/results/synthtown_default/.
base: synthtown.yaml
data:
  synthtown: default
segmentation:
  per_traversal: 100
  teacher: {overrides: {trainer: {max_epochs: 8}}}
  retrain: {overrides: {trainer: {max_epochs: 6}}}
netvlad:
  ld: {overrides: {trainer: {max_epochs: 3, limit_train_batches: 100}}}
  sd: {overrides: {trainer: {max_epochs: 3, limit_train_batches: 100}}}
fusion:
  overrides: {trainer: {max_epochs: 10}}
