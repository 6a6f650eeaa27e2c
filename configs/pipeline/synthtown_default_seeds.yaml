# The SynthTown `default` benchmark (synthtown_default.yaml) trained with three seeds: every
# metric as mean ± std over the seeds and every hybrid gain with a paired bootstrap 95 %
# interval (docs/reproducibility.md). About 30 min of CPU a seed on 2 cores.
#   semloc pipeline --config configs/pipeline/synthtown_default_seeds.yaml --out runs/pipeline/synthtown_default_seeds
# Its report is committed as benchmarks/results/synthtown_default_seeds/.
base: synthtown_default.yaml
seeds: [0, 1, 2]
