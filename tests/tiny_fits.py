"""The `semloc fit` overrides shared by the tests that train NetVLAD on SynthTown `tiny`."""

from pathlib import Path


def tiny_netvlad_arguments(data: Path, runs: Path) -> list[str]:
    """Overrides of configs/netvlad/synthtown_rgb.yaml for a seconds-long fit on ``data``
    (SynthTown `tiny`) logging into ``runs``: tiny's route is ~150 m, so the guard gap
    and the TNS shrink until each split holds tuples; AlexNet from random weights, 16
    clusters, 72x96 images."""
    return [
        f"--data.root={data}",
        "--data.generate=null",
        "--data.resplit=true",
        "--data.split_gap_m=10",
        "--data.image_size=[72,96]",
        "--model.init_args.backbone=alexnet",
        "--model.init_args.pretrained=null",
        "--model.init_args.trainable_from=conv2",
        "--model.init_args.tns_m=10",
        "--model.init_args.positive_radius_m=5",
        "--model.init_args.num_clusters=16",
        f"--model.init_args.centroids_cache={runs / 'centroids.pt'}",
        f"--trainer.default_root_dir={runs}",
        f"--trainer.logger.init_args.save_dir={runs}",
        "--trainer.logger.init_args.version=0",
        "--trainer.enable_progress_bar=false",
        "--trainer.log_every_n_steps=2",
    ]
