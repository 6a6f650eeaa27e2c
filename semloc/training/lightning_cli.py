"""``semloc fit|validate|test|predict``: Lightning's own CLI over any semloc task.

Its own module so that the command line (:mod:`semloc.cli`) and the pipeline's training
stages (:mod:`semloc.pipeline.training`) both import it without importing each other.
"""

from __future__ import annotations

from collections.abc import Sequence

LIGHTNING_COMMANDS = ("fit", "validate", "test", "predict")


def run_lightning_cli(argv: Sequence[str] | None) -> None:
    """Run LightningCLI with any task (``model.class_path``) and the shared
    :class:`~semloc.data.datamodule.GeoDataModule`; ``argv`` None reads the command line."""
    import lightning as L
    from lightning.pytorch.cli import LightningCLI

    from semloc.data.datamodule import GeoDataModule

    LightningCLI(
        L.LightningModule,
        GeoDataModule,
        subclass_mode_model=True,
        auto_configure_optimizers=False,
        save_config_kwargs={"overwrite": True},
        args=None if argv is None else list(argv),
    )
