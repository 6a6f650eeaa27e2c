# The SynthTown `default` benchmark (synthtown_default.yaml) with its test lists re-ranked
# by SIFT matches, plain and semantic (issue 26 §2), at a 240x320 matching size (the
# 160x120 renders enlarged bilinearly, as SPED's thumbnails are):
#   semloc pipeline --config configs/pipeline/synthtown_default_rerank.yaml --out runs/pipeline/synthtown_default_rerank
# Every stage before `fusion` has the keys of synthtown_default.yaml's, so a finished run
# of that config in the same folder is reused up to `stores`.
base: synthtown_default.yaml
rerank:
  methods: [ld_netvlad, sd_netvlad, hybrid_dl, hybrid_adaptive]
  matcher: sift
  k: 10
  rule: inliers
  semantic: [filter, static, fitted]   # each beside plain re-ranking, from the same matches
  size: [240, 320]
  max_keypoints: 512
# FusionNet (hybrid_fl, 0.27 R@1 in the committed report, never the best method) trains
# one epoch here instead of 10: it is not re-ranked, and the other methods' lists do not
# depend on it. Every stage before `fusion` keeps synthtown_default.yaml's keys.
fusion:
  overrides: {trainer: {max_epochs: 1}}
