# The demo pipeline (synthtown.yaml, SynthTown `small`) trained with three seeds: every
# metric as mean ± std over the seeds and every hybrid gain with a paired bootstrap 95 %
# interval (docs/reproducibility.md). About three demos of CPU time.
#   semloc pipeline --config configs/pipeline/synthtown_seeds.yaml --out runs/demo-seeds
base: synthtown.yaml
seeds: [0, 1, 2]
