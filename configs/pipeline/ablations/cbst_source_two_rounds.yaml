# Self-training variant (issue 10 §3): the CBST + source recipe (cbst_with_source.yaml)
# with a second round. Round 0 is that recipe (the teacher labels the daytime traversals);
# in round 1 its student, which has learnt night, rain and snow from the `conditions`
# augmentation, labels the train/val images of every traversal, and a new student starts
# from it and trains on those class-balanced pixels with the horizon-adjusted source.
#   semloc pipeline --config configs/pipeline/ablations/cbst_source_two_rounds.yaml \
#       --out runs/pipeline/ablations/cbst_source_two_rounds
base: cbst_with_source.yaml
segmentation:
  rounds: 2
  relabel_traversals: [overcast, sunny, long-term, streetview, dusk, night, rain, snow, winter]
