"""``semloc export``: a trained checkpoint, or a built network, as a zoo model bundle.

Layout of a model bundle (written atomically: a temporary sibling folder, renamed)::

    model.yaml           network class (allow-listed) + its arguments, input modality,
                         image size and normalisation, descriptor dim and kind, PCA,
                         weights file / dtype / sha256, source checkpoint
    weights.safetensors  the plain nn.Module's state dict (no Lightning, no pickle)
    metrics.json         validation metrics recorded by the training run
    training.yaml        the training config echo: model and datamodule hyper-parameters
    model.onnx           optional, checked against PyTorch (see semloc.zoo.onnx_export)
    SHA256SUMS           sha256 of every other file

The checkpoint is read with ``torch.load(weights_only=True)``; its Lightning class must be
one of :data:`TASKS`, which is rebuilt from the saved hyper-parameters without any
pretrained-weight download and given the checkpoint's state dict; its ``net`` is what is
exported. With ``dtype="float16"`` the weight matrices (tensors of two or more
dimensions) are stored in half precision and loaded back as float32; vectors
(biases, batch-norm statistics, PCA means and eigenvalues) stay float32.
"""

from __future__ import annotations

import importlib
import inspect
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from torch import nn

from semloc import __version__
from semloc.descriptors.handcrafted import descriptor_dim
from semloc.errors import SemlocInputError
from semloc.io import NO_SPACE_ERRNOS, no_space, write_json_atomic
from semloc.models.checkpoint import read_checkpoint
from semloc.reporting.tensorboard import logged_scalars
from semloc.zoo.architectures import Architecture, architecture_of, build_network
from semloc.zoo.bundle import plain, sha256_file, write_yaml, writing_bundle
from semloc.zoo.model import (
    METRICS_FILE,
    MODEL_FILE,
    MODEL_FORMAT,
    ONNX_FILE,
    TRAINING_FILE,
    WEIGHTS_FILE,
    load_weights,
)

DATAMODULE_KEY = "datamodule_hyper_parameters"
# Lightning class -> (module, class, constructor overrides that avoid loading pretrained weights)
TASKS: dict[str, tuple[str, str, dict[str, Any]]] = {
    "semloc.tasks.place_recognition.PlaceRecognitionModule": (
        "semloc.tasks.place_recognition",
        "PlaceRecognitionModule",
        {"pretrained": None},
    ),
    "semloc.tasks.segmentation.SegmentationModule": (
        "semloc.tasks.segmentation",
        "SegmentationModule",
        {"encoder_weights": None, "init_checkpoint": None},
    ),
    "semloc.tasks.fusion.FusionModule": ("semloc.tasks.fusion", "FusionModule", {}),
}
# hyper-parameter that identifies each task in checkpoints saved without LightningCLI
_SIGNATURE = {"backbone": 0, "encoder": 1, "variant": 2}
MODALITIES = {
    "place_recognition": ("rgb", "segmentation"),
    "segmentation": ("rgb",),
    "fusion": ("descriptors",),
}
DTYPES = {"float32": torch.float32, "float16": torch.float16}


# ------------------------------------------------------------------------- checkpoints
def lightning_class(saved: dict[str, Any], path: Path) -> str:
    """The checkpoint's LightningModule class path, which must be one of :data:`TASKS`."""
    hparams = saved.get("hyper_parameters") or {}
    class_path = hparams.get("_class_path")
    if class_path is None:
        found = [name for name in _SIGNATURE if name in hparams]
        class_path = list(TASKS)[_SIGNATURE[found[0]]] if found else None
    if class_path not in TASKS:
        raise SemlocInputError(
            f"{path}: a {class_path or 'unknown'} checkpoint; export takes "
            f"{', '.join(c.rsplit('.', 1)[1] for c in TASKS)}"
        )
    return class_path


def network_from_checkpoint(saved: dict[str, Any], path: Path) -> tuple[nn.Module, str]:
    """The trained plain network of a checkpoint and the checkpoint's Lightning class."""
    class_path = lightning_class(saved, path)
    module_name, class_name, overrides = TASKS[class_path]
    task = getattr(importlib.import_module(module_name), class_name)
    accepted = inspect.signature(task.__init__).parameters
    hparams = dict(saved.get("hyper_parameters") or {})
    kwargs = {k: v for k, v in hparams.items() if k in accepted} | overrides
    state = saved["state_dict"]
    if "in_dim" in accepted and kwargs.get("in_dim") is None and "net.input_mean" in state:
        kwargs["in_dim"] = int(state["net.input_mean"].shape[0])  # fusion: set at fit set-up
    module = task(**kwargs)
    try:
        module.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        reason = " ".join(str(exc).split())[:300]
        raise SemlocInputError(f"{path}: weights do not fit {class_name} ({reason})") from None
    return module.net, class_path


def _tensorboard_metrics(run: Path, epoch: int) -> dict[str, float]:
    """``val/*`` scalars logged at the checkpoint's epoch by a TensorBoard logger in ``run``."""
    logged = logged_scalars(run)
    steps = {step for step, value in logged.get("epoch", []) if int(value) == epoch}
    metrics = {}
    for tag, events in logged.items():
        values = [value for step, value in events if step in steps]
        if tag.startswith("val/") and values:
            metrics[tag] = round(values[-1], 6)
    return metrics


def checkpoint_metrics(path: Path, saved: dict[str, Any]) -> dict[str, Any]:
    """The validation metrics a training run recorded for this checkpoint.

    The monitored score from each ``ModelCheckpoint`` callback state, and every
    ``val/*`` scalar that a TensorBoard logger wrote at the checkpoint's epoch when the
    run folder (``<version>/checkpoints/<file>.ckpt``) still holds its event files.
    """
    metrics: dict[str, float] = {}
    sources = []
    for key, state in (saved.get("callbacks") or {}).items():
        score = state.get("current_score") if isinstance(state, dict) else None
        if key.startswith("ModelCheckpoint") and state.get("monitor") and score is not None:
            metrics[state["monitor"]] = round(float(score), 6)
            sources.append("ModelCheckpoint state")
    epoch = saved.get("epoch")
    if epoch is not None:
        logged = _tensorboard_metrics(path.resolve().parent.parent, int(epoch))
        if logged:
            metrics.update(logged)
            sources.append("TensorBoard events of the run")
    return {
        "epoch": epoch,
        "global_step": saved.get("global_step"),
        "metrics": dict(sorted(metrics.items())),
        "sources": sorted(set(sources)) or ["none: the checkpoint records no validation metrics"],
    }


# ------------------------------------------------------------------------------ export
def _input_spec(
    net: nn.Module, task: str, modality: str, image_size: Sequence[int] | None
) -> dict[str, Any]:
    if modality not in MODALITIES[task]:
        raise SemlocInputError(
            f"a {task} network takes {' or '.join(MODALITIES[task])} input, not {modality!r}"
        )
    if modality == "descriptors":
        return {"modality": modality, "dim": net.in_dim, "normalisation": "zero-centred inside"}
    if image_size is None or len(image_size) != 2:
        raise SemlocInputError(f"a {task} network needs its image size (H, W), got {image_size}")
    # Backbone or SegmentationNet: both carry their ``mean`` and ``std`` tuples
    normaliser: Any = net.backbone if task == "place_recognition" else net
    return {
        "modality": modality,
        "image_size": [int(v) for v in image_size],
        "resize": "nearest" if modality == "segmentation" else "bilinear",
        "value_range": [0.0, 1.0],
        "normalisation": {
            "mean": list(normaliser.mean),
            "std": list(normaliser.std),
            "applied": "inside the network",
        },
    }


def _descriptor_spec(net: nn.Module, task: str, grids: Sequence[int]) -> dict[str, Any]:
    if task == "place_recognition":
        return {"kind": "netvlad", "dim": net.descriptor_dim, "normalisation": "l2"}
    if task == "segmentation":
        dim = descriptor_dim(grids)
        return {"kind": "class_ratio_pyramid", "grids": list(grids), "dim": dim}
    return {"kind": "fusion", "dim": net.out_dim, "normalisation": "l2"}


def _pca_spec(net: nn.Module) -> dict[str, Any] | None:
    projection = getattr(net, "projection", None)
    if projection is None:
        return None
    return {"input_dim": projection.d_in, "dim": projection.d_out, "whiten": projection.whiten}


def _stored_state(net: nn.Module, dtype: str) -> dict[str, torch.Tensor]:
    """The state dict as contiguous CPU tensors, weight matrices in ``dtype``."""
    if dtype not in DTYPES:
        raise SemlocInputError(f"dtype must be one of {', '.join(DTYPES)}, got {dtype!r}")
    state = {}
    for key, value in net.state_dict().items():
        value = value.detach().cpu()
        if value.is_floating_point() and value.ndim >= 2:
            value = value.to(DTYPES[dtype])
        state[key] = value.contiguous()
    return state


def _onnx_input_shape(spec: dict[str, Any]) -> tuple[int, ...]:
    if spec["input"]["modality"] == "descriptors":
        return (int(spec["input"]["dim"]),)
    return (3, *spec["input"]["image_size"])


def export_network(
    net: nn.Module,
    out: str | os.PathLike,
    *,
    name: str | None = None,
    modality: str = "rgb",
    image_size: Sequence[int] | None = None,
    descriptor_grids: Sequence[int] = (1, 2),
    metrics: dict[str, Any] | None = None,
    training: dict[str, Any] | None = None,
    source: dict[str, Any] | None = None,
    dtype: str = "float32",
    onnx: bool = False,
) -> Path:
    """Write ``net`` (an allow-listed plain network) as a model bundle at ``out``.

    Args:
        name: the bundle's name (default: the folder name).
        modality, image_size: what the network sees: ``rgb`` / ``segmentation`` images
            of (H, W), or ``descriptors`` for a fusion network (no size).
        descriptor_grids: the class-ratio pyramid of a segmentation network's descriptor.
        metrics, training, source: ``metrics.json``, ``training.yaml`` and the
            ``source`` entry of ``model.yaml``.
        dtype: ``float32`` or ``float16`` storage of the weight matrices.
        onnx: also write ``model.onnx``, checked against PyTorch (extra ``[onnx]``).
    """
    out = Path(out)
    architecture: Architecture = architecture_of(net)
    task = architecture.task
    state = _stored_state(net, dtype)
    spec: dict[str, Any] = {
        "format": MODEL_FORMAT,
        "name": name or out.name,
        "task": task,
        "class": architecture.name,
        "architecture": architecture.arguments(net),
        "input": _input_spec(net, task, modality, image_size),
        "descriptor": _descriptor_spec(net, task, descriptor_grids),
        "pca": _pca_spec(net),
        "weights": {
            "file": WEIGHTS_FILE,
            "dtype": dtype,
            "parameters": sum(p.numel() for p in net.parameters()),
        },
        "source": source or {},
        "created_with": f"semloc {__version__}",
    }
    with writing_bundle(out) as tmp:
        _save_weights(state, tmp / WEIGHTS_FILE, Path(out))
        spec["weights"]["sha256"] = sha256_file(tmp / WEIGHTS_FILE)
        if onnx:  # of the network as loaded back, with the stored (maybe rounded) weights
            from semloc.zoo.onnx_export import export_onnx

            stored = build_network(spec["class"], plain(spec["architecture"]), tmp / MODEL_FILE)
            load_weights(stored, tmp / WEIGHTS_FILE)
            spec["onnx"] = export_onnx(stored, _onnx_input_shape(spec), tmp / ONNX_FILE)
        write_yaml(tmp / MODEL_FILE, spec)
        write_json_atomic(tmp / METRICS_FILE, plain(metrics or {}))
        write_yaml(tmp / TRAINING_FILE, training or {})
    return out


def _save_weights(state: dict[str, torch.Tensor], path: Path, out: Path) -> None:
    """safetensors' ``save_file``, a full disk as one line naming the bundle ``out``: its
    Rust writer reports ENOSPC / EDQUOT as a ``SafetensorError`` ("... (os error 28)"),
    which the OSError handlers of :func:`semloc.io.atomic_dir` do not see."""
    from safetensors import SafetensorError
    from safetensors.torch import save_file

    try:
        save_file(state, str(path), metadata={"format": MODEL_FORMAT})
    except SafetensorError as exc:
        if any(f"(os error {code})" in str(exc) for code in NO_SPACE_ERRNOS):
            raise no_space(out) from None
        raise


def export_checkpoint(
    checkpoint: str | os.PathLike,
    out: str | os.PathLike,
    name: str | None = None,
    dtype: str = "float32",
    onnx: bool = False,
) -> Path:
    """Export a PlaceRecognitionModule, SegmentationModule or FusionModule checkpoint.

    Input modality and image size come from the datamodule hyper-parameters saved in
    the checkpoint (GeoDataModule's defaults when absent), metrics from
    :func:`checkpoint_metrics`, the config echo from both hyper-parameter sets.
    """
    from semloc.data.datamodule import GeoDataModule

    checkpoint = Path(checkpoint)
    saved = read_checkpoint(checkpoint)
    net, class_path = network_from_checkpoint(saved, checkpoint)
    hparams = dict(saved.get("hyper_parameters") or {})
    data = dict(saved.get(DATAMODULE_KEY) or {})
    defaults = inspect.signature(GeoDataModule).parameters
    task = architecture_of(net).task
    fixed = {"segmentation": "rgb", "fusion": "descriptors"}.get(task)
    modality = fixed or data.get("modality", "rgb")
    return export_network(
        net,
        out,
        name=name,
        modality=modality,
        image_size=data.get("image_size", defaults["image_size"].default),
        descriptor_grids=hparams.get("descriptor_grids", (1, 2)),
        metrics=checkpoint_metrics(checkpoint, saved),
        training={"model": hparams, "data": data},
        source={
            "checkpoint": checkpoint.name,
            "checkpoint_sha256": sha256_file(checkpoint),
            "lightning_class": class_path,
            "epoch": saved.get("epoch"),
            "global_step": saved.get("global_step"),
        },
        dtype=dtype,
        onnx=onnx,
    )
