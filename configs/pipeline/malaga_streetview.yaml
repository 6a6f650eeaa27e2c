# The thesis's second dataset (Section 4.2): Malaga Streetview Challenge, sparse
# wide-baseline queries, 70 m negative threshold, 25 m positives. For users who have it:
#   semloc pipeline --config configs/pipeline/malaga_streetview.yaml --out runs/pipeline/malaga_streetview
data:
  path: ../../data/Malaga-Streetview-Challenge
  format: malaga-streetview
  resplit: true
  split_gap_m: 70.0           # guard gap at least the negative threshold
segmentation:
  source_path: ../../data/CamVid
  horizon_adjusted_source: true
  per_traversal: 150
  image_size: [240, 320]
  teacher: {config: ../segmentation/camvid.yaml}
  retrain: {config: ../segmentation/robotcar_seasons_retrain2.yaml}   # same recipe, thesis sizes
# The thesis segmented Malaga with the RobotCar Retrained-2 model, without retraining. To do
# the same, replace the segmentation section above with the checkpoint (relative to this
# file; the `ckpt` of <out>/retrain/stage.json of a robotcar_seasons.yaml run). There is then
# no teacher or retrain stage, and no image is picked out of the localization table:
# segmentation:
#   reuse: ../../runs/pipeline/robotcar_seasons/retrain/tb/version_0/checkpoints/best-epoch=NN.ckpt
#   image_size: [240, 320]
netvlad:
  ld: {config: ../netvlad/malaga_streetview_rgb.yaml}
  sd: {config: ../netvlad/malaga_streetview_seg.yaml}
fusion:
  config: ../fusion/robotcar_seasons.yaml
  overrides: {model: {init_args: {tns_m: 70.0, positive_radius_m: 25.0}}}
keypoint: {method: sift, max_keypoints: 1000, ratio: 0.8}
hybrid:
  pairs:
    hybrid_dl: [ld_netvlad, sd_netvlad]
    hybrid_dl_keypoint: [ld_keypoint, sd_handcrafted]
evaluation: {radius_m: 25.0, k: 10, batch_size: 32}
