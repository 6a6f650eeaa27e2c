"""The pipeline's YAML config: read, merge ``--quick``, validate every field before any work.

A config (``configs/pipeline/<dataset>.yaml``) has one section per stage group; the
training sections point at the ordinary ``semloc fit`` configs (paths relative to
the pipeline config's folder) plus ``overrides`` merged over them, so that a stage
trains exactly what ``semloc fit --config`` would. A top-level ``quick`` section is
deep-merged over the rest by ``--quick`` (the CI-sized run). Unknown keys and wrong
types are refused with the dotted name of the field, before the first stage runs.
"""

from __future__ import annotations

import copy
import hashlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from semloc.errors import SemlocInputError
from semloc.retrieval.hybrid import FUSION_RULES
from semloc.retrieval.methods import SINGLE_METHODS

# section -> field -> (type(s), default); a default of REQUIRED must be given.
REQUIRED = object()
_TRAINING = {"config": (str, REQUIRED), "overrides": (dict, {})}
SCHEMA: dict[str, dict[str, tuple[Any, Any]]] = {
    "data": {
        "synthtown": (str, None),  # a preset generated into <out>/data ...
        "seed": (int, 0),
        "path": (str, None),  # ... or an existing dataset folder read by `format`
        "format": (str, None),
        "query_traversals": (list, None),
        "resplit": (bool, False),
        "split_gap_m": ((int, float), 25.0),
        "split_variant": (int, 0),
    },
    "segmentation": {
        "source": (str, None),  # labelled source set, relative to the data folder ...
        "source_path": (str, None),  # ... or a folder relative to the config (e.g. CamVid)
        "horizon_adjusted_source": (bool, False),  # Retrained-2: + the source, horizon moved
        "query_traversals": (list, None),  # traversals to pseudo-label (all queries when None)
        "per_traversal": (int, 150),
        "image_size": (list, None),
        "teacher": (dict, REQUIRED),
        "retrain": (dict, REQUIRED),
    },
    "netvlad": {"ld": (dict, REQUIRED), "sd": (dict, REQUIRED)},
    "fusion": _TRAINING,
    "keypoint": {
        "method": (str, "sift"),
        "max_keypoints": (int, 500),
        "ratio": ((int, float), 1.0),
    },
    "hybrid": {"pairs": (dict, {"hybrid_dl": ["ld_netvlad", "sd_netvlad"]})},
    "evaluation": {
        "radius_m": ((int, float), 25.0),
        "k": (int, 10),
        "gallery_rows": (int, 6),
        "batch_size": (int, 64),
    },
}


def deep_merge(base: Mapping, update: Mapping) -> dict:
    """``base`` with ``update`` merged in: nested mappings merge, anything else replaces."""
    merged = copy.deepcopy(dict(base))
    for key, value in update.items():
        if isinstance(value, Mapping) and isinstance(merged.get(key), Mapping):
            merged[key] = deep_merge(merged[key], value)
        else:
            merged[key] = copy.deepcopy(value)
    return merged


def _check_section(name: str, given: Any, schema: Mapping[str, tuple[Any, Any]]) -> dict:
    if not isinstance(given, Mapping):
        raise SemlocInputError(f"{name}: expected a mapping, got {type(given).__name__}")
    unknown = sorted(set(given) - set(schema))
    if unknown:
        raise SemlocInputError(f"{name}.{unknown[0]}: unknown field (known: {', '.join(schema)})")
    out = {}
    for field, (types, default) in schema.items():
        if field not in given or given[field] is None:
            if default is REQUIRED:
                raise SemlocInputError(f"{name}.{field}: required field missing")
            out[field] = copy.deepcopy(default)
            continue
        value = given[field]
        if not isinstance(value, types) or isinstance(value, bool) != (types is bool):
            expected = types.__name__ if isinstance(types, type) else "a number"
            raise SemlocInputError(f"{name}.{field}: expected {expected}, got {value!r}")
        out[field] = value
    return out


def _training(name: str, given: Any, folder: Path) -> dict:
    """A ``{config, overrides}`` training section with its fit config resolved to a file."""
    section = _check_section(name, given, _TRAINING)
    path = (folder / section["config"]).resolve()
    if not path.is_file():
        raise SemlocInputError(f"{name}.config: {path} not found")
    digest = hashlib.sha256(path.read_bytes()).hexdigest()  # an edit of the file reruns the stage
    return {"config": str(path), "config_sha256": digest, "overrides": section["overrides"]}


def _hybrid_pairs(pairs: Mapping) -> dict[str, dict]:
    """Each ``name: [LD, SD]`` or ``name: {inputs: [LD, SD], rule: eq3.6|linear}`` entry as
    ``{"inputs": [LD, SD], "rule": rule}`` (Eq. 3.6 by default)."""
    out = {}
    for name, pair in pairs.items():
        if name in SINGLE_METHODS:
            raise SemlocInputError(f"hybrid.pairs.{name}: the name of a single method")
        entry = dict(pair) if isinstance(pair, Mapping) else {"inputs": pair}
        inputs, rule = entry.pop("inputs", None), entry.pop("rule", "eq3.6")
        if entry:
            raise SemlocInputError(f"hybrid.pairs.{name}.{next(iter(entry))}: unknown field")
        if not (
            isinstance(inputs, list) and len(inputs) == 2 and set(inputs) <= set(SINGLE_METHODS)
        ):
            raise SemlocInputError(
                f"hybrid.pairs.{name}: expected [LD method, SD method] from "
                f"{', '.join(SINGLE_METHODS)}, got {inputs!r}"
            )
        if rule not in FUSION_RULES:
            raise SemlocInputError(
                f"hybrid.pairs.{name}.rule: one of {', '.join(FUSION_RULES)}, got {rule!r}"
            )
        out[name] = {"inputs": list(inputs), "rule": rule}
    return out


def validate(raw: Mapping, folder: Path) -> dict:
    """The complete, checked config of a raw mapping whose relative paths start at ``folder``."""
    unknown = sorted(set(raw) - set(SCHEMA))
    if unknown:
        raise SemlocInputError(f"{unknown[0]}: unknown section (known: {', '.join(SCHEMA)})")
    cfg = {name: _check_section(name, raw.get(name, {}), schema) for name, schema in SCHEMA.items()}
    data = cfg["data"]
    if (data["synthtown"] is None) == (data["path"] is None):
        raise SemlocInputError("data: give exactly one of data.synthtown (a preset) or data.path")
    if data["path"] is not None:
        data["path"] = str((folder / data["path"]).resolve())
    seg = cfg["segmentation"]
    if (seg["source"] is None) == (seg["source_path"] is None):
        raise SemlocInputError("segmentation: give exactly one of source or source_path")
    if seg["source_path"] is not None:
        seg["source_path"] = str((folder / seg["source_path"]).resolve())
    for part in ("teacher", "retrain"):
        seg[part] = _training(f"segmentation.{part}", seg[part], folder)
    for part in ("ld", "sd"):
        cfg["netvlad"][part] = _training(f"netvlad.{part}", cfg["netvlad"][part], folder)
    cfg["fusion"] = _training("fusion", raw.get("fusion", {}), folder)
    if cfg["keypoint"]["method"] not in ("sift", "orb"):
        raise SemlocInputError(f"keypoint.method: sift or orb, got {cfg['keypoint']['method']!r}")
    cfg["hybrid"]["pairs"] = _hybrid_pairs(cfg["hybrid"]["pairs"])
    return cfg


# where a config names a file or folder: (section path, field)
PATH_FIELDS = (
    (("data",), "path"),
    (("segmentation",), "source_path"),
    (("segmentation", "teacher"), "config"),
    (("segmentation", "retrain"), "config"),
    (("netvlad", "ld"), "config"),
    (("netvlad", "sd"), "config"),
    (("fusion",), "config"),
)


def _absolute_paths(raw: dict, folder: Path) -> dict:
    """``raw`` (and its ``quick`` section) with relative path fields resolved from ``folder``,
    so that a variant and its base each name files relative to themselves."""
    for scope in (raw, raw.get("quick")):
        for sections, field in PATH_FIELDS:
            node = scope
            for name in sections:
                node = node.get(name) if isinstance(node, Mapping) else None
            if isinstance(node, dict) and isinstance(node.get(field), str):
                node[field] = str((folder / node[field]).resolve())
    return raw


def _read_raw(path: Path, seen: tuple[Path, ...] = ()) -> dict:
    """The YAML mapping of ``path`` merged over the chain of its ``base`` configs."""
    path = path.resolve()
    if path in seen:
        raise SemlocInputError(f"{path}: base configs form a cycle")
    if not path.is_file():
        raise SemlocInputError(f"{path}: pipeline config not found")
    try:
        raw = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise SemlocInputError(f"{path}: not valid YAML ({exc})") from None
    if not isinstance(raw, Mapping):
        raise SemlocInputError(f"{path}: expected a mapping of sections")
    raw = _absolute_paths(copy.deepcopy(dict(raw)), path.parent)
    base = raw.pop("base", None)
    if base is None:
        return raw
    if not isinstance(base, str):
        raise SemlocInputError(f"{path}: base: expected the path of another pipeline config")
    return deep_merge(_read_raw(path.parent / base, (*seen, path)), raw)


def load_config(path: str | Path, quick: bool = False) -> dict:
    """Read and validate a pipeline config; ``quick`` merges its ``quick`` section first.

    ``base: other.yaml`` (relative to the file) makes a config a variant of another:
    its sections are deep-merged over the base's. Relative paths start at the folder
    of the file that names them."""
    path = Path(path)
    raw = _read_raw(path)
    quick_section = raw.pop("quick", {}) or {}
    if quick:
        raw = deep_merge(raw, quick_section)
    try:
        return validate(raw, path.parent)
    except SemlocInputError as exc:
        raise SemlocInputError(f"{path}: {exc}") from None
