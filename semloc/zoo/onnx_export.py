"""Optional ONNX export of a bundle's network, checked against PyTorch (extra ``[onnx]``).

``torch.onnx.export(dynamo=True)`` (torch 2.14; it needs ``onnxscript``) traces the
network at the bundle's input size with a dynamic batch dimension; the file is then
run with ``onnxruntime`` on a batch of another size and its output compared with the
PyTorch output of the same batch. Input: what :meth:`ZooModel.preprocess` returns
(``[0, 1]`` RGB at the bundle's size, or descriptor vectors); output: the network's.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from semloc.errors import SemlocInputError

EXTRA_HINT = "pip install -e '.[onnx]' (onnx, onnxruntime, onnxscript)"
ONNX_PACKAGES = ("onnx", "onnxruntime", "onnxscript")
MAX_ABS_DIFF = 1e-4


def onnx_available() -> bool:
    """True when the optional ONNX packages are installed."""
    return all(importlib.util.find_spec(name) is not None for name in ONNX_PACKAGES)


def _example(input_shape: tuple[int, ...], batch: int, seed: int) -> Tensor:
    return torch.rand((batch, *input_shape), generator=torch.Generator().manual_seed(seed))


def export_onnx(net: nn.Module, input_shape: tuple[int, ...], path: Path) -> dict[str, Any]:
    """Write ``net`` as ONNX to ``path`` and check it; returns what ``model.yaml`` records.

    ``input_shape`` is one sample's shape (``(3, H, W)`` or ``(D,)``). Raises
    :class:`SemlocInputError` when the extra is missing or the outputs differ by more
    than :data:`MAX_ABS_DIFF`.
    """
    if not onnx_available():
        raise SemlocInputError(f"ONNX export needs the optional packages: {EXTRA_HINT}")
    import onnxruntime

    net = net.eval()
    batch = torch.export.Dim("batch", min=1, max=1024)
    dynamic = ({0: batch},)
    with torch.no_grad():
        torch.onnx.export(
            net,
            (_example(input_shape, 2, 0),),
            str(path),
            input_names=["input"],
            output_names=["output"],
            dynamo=True,
            dynamic_shapes=dynamic,
            verbose=False,
            external_data=False,
        )
        check = _example(input_shape, 3, 1)
        expected = net(check).numpy()
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    (got,) = session.run(None, {"input": check.numpy()})
    diff = float(np.abs(got - expected).max())
    if not diff <= MAX_ABS_DIFF:
        raise SemlocInputError(
            f"{path}: ONNX output differs from PyTorch by {diff:.3g} (> {MAX_ABS_DIFF:g})"
        )
    return {
        "file": path.name,
        "input": "input",
        "output": "output",
        "dynamic_batch": True,
        "max_abs_diff_vs_pytorch": diff,
        "checked_with": f"onnxruntime {onnxruntime.__version__}, batch of {len(check)}",
    }
