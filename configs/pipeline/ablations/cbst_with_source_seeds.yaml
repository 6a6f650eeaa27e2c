# cbst_with_source.yaml over the three seeds of synthtown_default_seeds.yaml: does the
# better student (+0.072 mIoU over its teacher in seed 0) localize better than the
# default recipe's, beyond a seed's spread?
#   semloc pipeline --config configs/pipeline/ablations/cbst_with_source_seeds.yaml \
#       --out runs/pipeline/ablations/cbst_with_source_seeds
base: cbst_with_source.yaml
seeds: [0, 1, 2]
