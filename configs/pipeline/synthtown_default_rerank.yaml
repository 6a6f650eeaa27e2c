# The SynthTown `default` benchmark (synthtown_default.yaml) with its test lists re-ranked
# by SIFT matches, plain and semantic (issue 26 §2), at a 240x320 matching size (the
# 160x120 renders enlarged bilinearly, as SPED's thumbnails are):
#   semloc pipeline --config configs/pipeline/synthtown_default_rerank.yaml --out runs/pipeline/synthtown_default_rerank
# Every stage before `rerank` has the keys of synthtown_default.yaml's, so a finished run
# of that config in the same folder is reused and only `rerank` and `report` run.
base: synthtown_default.yaml
rerank:
  methods: [ld_netvlad, sd_netvlad, hybrid_dl, hybrid_adaptive]
  matcher: sift
  k: 10
  rule: inliers
  semantic: [filter, static, fitted]   # each beside plain re-ranking, from the same matches
  size: [240, 320]
  max_keypoints: 512
