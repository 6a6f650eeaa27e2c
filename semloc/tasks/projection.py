"""`semloc pca`: add a PCA(+whitening) projection to a trained NetVLAD checkpoint.

The thesis reduces the 32K-d VGG16 descriptors to 16K (and to 4K in the fusion
ablation) by PCA fitted on training descriptors. This step embeds the training
split's database and query images with the trained network (images built exactly
as in training, from the checkpoint's datamodule settings), fits the projection,
and writes a new inference checkpoint whose model carries the projection; the
original checkpoint is left untouched.
"""

from __future__ import annotations

from pathlib import Path

import torch

from semloc.data.datamodule import GeoDataModule
from semloc.errors import SemlocInputError, require_file
from semloc.io import write_with_atomic
from semloc.tasks.extract import datamodule_settings
from semloc.tasks.place_recognition import PlaceRecognitionModule
from semloc.training.mining import compute_descriptors

# training state that no longer matches a model with a projection
_DROPPED_KEYS = ("optimizer_states", "lr_schedulers", "loops", "callbacks", "semloc_miner")


def add_pca(
    checkpoint: str | Path,
    out: str | Path,
    dim: int,
    whiten: bool = True,
    data: str | Path | None = None,
) -> Path:
    """Write ``out``: ``checkpoint``'s model followed by a ``dim``-d PCA of its descriptors."""
    checkpoint, out = Path(checkpoint), Path(out)
    require_file(checkpoint, "checkpoint")
    if out.resolve() == checkpoint.resolve():
        raise SemlocInputError(f"{out}: refusing to overwrite the input checkpoint")
    base = PlaceRecognitionModule.load_from_checkpoint(checkpoint, map_location="cpu")
    saved = torch.load(checkpoint, map_location="cpu", weights_only=False)
    root = data or saved.get("datamodule_hyper_parameters", {}).get("root")
    if root is None:
        raise SemlocInputError(f"{checkpoint}: no dataset recorded; pass --data")
    dm = GeoDataModule(str(root), **datamodule_settings(checkpoint, None))
    dm.setup()
    database, queries = dm.split("train")
    descriptors = torch.cat(
        [compute_descriptors(base.net, dm.loader(t)) for t in (database, queries)]
    )
    hparams = {**base.hparams, "pca_dim": dim, "pca_whiten": whiten, "pretrained": None}
    model = PlaceRecognitionModule(**hparams)
    missing, unexpected = model.net.load_state_dict(base.net.state_dict(), strict=False)
    if unexpected or any(not k.startswith("projection.") for k in missing):
        raise SemlocInputError(
            f"{checkpoint}: weights do not match the model ({missing, unexpected})"
        )
    model.fit_projection(descriptors)
    for key in _DROPPED_KEYS:
        saved.pop(key, None)
    saved["state_dict"] = model.state_dict()
    saved["hyper_parameters"] = dict(model.hparams)
    write_with_atomic(out, lambda p: torch.save(saved, p))
    return out
