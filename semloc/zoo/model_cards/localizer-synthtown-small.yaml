name: localizer-synthtown-small
task: localizer
description: 'Full localizer: deeplab-synthtown-small + netvlad-ld/-sd-synthtown-small,
  decision-level Hybrid-VL (Eq. 3.6, W chosen on the validation queries), prior map
  = SynthTown `small` overcast-reference (descriptor stores, flat faiss indexes, table).'
data:
  dataset: SynthTown (procedural, embedded), seed 0; geographic splits
  generate: semloc data synthtown --preset small --seed 0 --out runs/data/synthtown-small-seed0
training:
  builder: scripts/build_demo_zoo.py
  steps:
  - semloc export --localizer --segmentation deeplab-synthtown-small --ld netvlad-ld-synthtown-small
    --sd netvlad-sd-synthtown-small --data runs/data/synthtown-small-seed0 --traversal
    overcast-reference --out BUNDLE
  fusion:
    method: decision
    w: 0.2
    k: 10
    reference: fusion_reference.npz
    reference_queries: 344 validation queries
  map:
    traversals:
    - overcast-reference
    count: 408
metrics:
  test/fused/recall@1: 0.9704
  test/fused/recall@5: 0.9892
  test/fused/recall@10: 0.9946
  test/ld/recall@1: 0.9194
  test/ld/recall@5: 0.9919
  test/ld/recall@10: 0.9946
  test/sd/recall@1: 0.9194
  test/sd/recall@5: 0.9785
  test/sd/recall@10: 0.9892
weights:
  path: ../../../zoo/bundles/localizer-synthtown-small
  format: semloc zoo bundle, float16 weights
sha256: d3b8f84348c2f7712b8e7ee2ae3817ae46f65ad704e0a293813aa438ddcb6861
size: 7663059
license: Apache-2.0 (code and weights; SynthTown data is generated)
