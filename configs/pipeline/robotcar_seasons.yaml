# The thesis's first dataset (Section 4.2): RobotCar Seasons, overcast-winter queries
# against the overcast-reference map, 25 m threshold. For users who have the data
# (visuallocalization.net) and CamVid; thesis-sized models want a GPU:
#   semloc pipeline --config configs/pipeline/robotcar_seasons.yaml --out runs/pipeline/robotcar_seasons
# Put the folders where `data.path` and `segmentation.source_path` say (relative to this
# file) or change them; the data stage reads and validates the set before any training.
data:
  path: ../../data/RobotCar-Seasons
  format: robotcar-seasons
  query_traversals: [overcast-winter]   # the evaluated queries (the localization table)
  resplit: true               # along-track thirds with a 25 m guard gap (Section 3.4)
  split_gap_m: 25.0
  # thesis_counts: robotcar-seasons  # (detected from format) the thesis's overcast-winter
  #                                  # query counts per split beside semloc's (split stage)
segmentation:
  source_path: ../../data/CamVid      # labelled source (SegNet layout)
  horizon_adjusted_source: true       # Retrained-2: pseudo labels + CamVid at RobotCar's horizon
  adjust_localization_horizon: true   # Fig. 4.4: the RobotCar images at CamVid's horizon (LD and SD)
  # Section 3.2: the daytime traversals are pseudo-labelled (not the night ones); each
  # loses its picks from its own queries, so overcast-winter keeps all its other queries
  query_traversals: [dawn, dusk, overcast-summer, overcast-winter, rain, snow, sun]
  per_traversal: 150
  image_size: [240, 320]
  teacher: {config: ../segmentation/camvid.yaml}
  retrain: {config: ../segmentation/robotcar_seasons_retrain2.yaml}
netvlad:
  ld: {config: ../netvlad/robotcar_seasons_rgb.yaml}
  sd: {config: ../netvlad/robotcar_seasons_seg.yaml}
fusion:
  config: ../fusion/robotcar_seasons.yaml
keypoint: {method: sift, max_keypoints: 1000, ratio: 0.8}
hybrid:
  pairs:
    hybrid_dl: [ld_netvlad, sd_netvlad]
    hybrid_dl_keypoint: [ld_keypoint, sd_handcrafted]
evaluation: {radius_m: 25.0, k: 10, batch_size: 32}
