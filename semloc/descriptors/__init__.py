"""Image descriptors: hand-crafted baselines (and, later, learnt ones) and their stores."""
