format: semloc-zoo-localizer/1
name: localizer-synthtown-small
models:
  segmentation: models/segmentation
  ld: models/ld
  sd: models/sd
fusion:
  method: decision
  w: 0.2
  k: 10
  reference: fusion_reference.npz
  reference_queries: 344 validation queries
map:
  table: map/manifest.csv
  traversals:
  - overcast-reference
  count: 408
  indexes:
    ld: map/ld-index
    sd: map/sd-index
  thumbnails:
    file: map/thumbnails.jpg
    size:
    - 48
    - 64
source:
  data: runs/data/synthtown-small-seed0
  split: as the LD model's training
created_with: semloc 0.1.0
