# cbst_source_two_rounds.yaml with training seed 1 (teacher, both students, and every
# later fit): whether the two-round student's gain over its teacher holds for another seed.
#   semloc pipeline --config configs/pipeline/ablations/cbst_source_two_rounds_seed1.yaml \
#       --out runs/pipeline/ablations/cbst_source_two_rounds_seed1
base: cbst_source_two_rounds.yaml
seeds: [1]
