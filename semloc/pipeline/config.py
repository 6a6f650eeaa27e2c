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

from semloc.data.splits import SPLIT_BY
from semloc.errors import (
    FINITE_NON_NEGATIVE,
    FINITE_POSITIVE,
    Check,
    SemlocInputError,
    check_fields,
    integer,
    list_of,
)
from semloc.fit.lightning_cli import config_files
from semloc.retrieval.list_fusion.adaptive import HYBRID_RULES
from semloc.retrieval.method_registry import SINGLE_METHODS
from semloc.retrieval.rerank.options import SEMANTIC_MODES, RerankOptions

# section -> field -> (type(s), default); a default of REQUIRED must be given.
REQUIRED = object()
SELECTIONS = ("thesis", "class_balanced")
# The thesis's published query counts per split (Section 4.2), of the traversal it evaluated:
# data.thesis_counts (or data.format) -> (traversal, {split: queries})
THESIS_QUERY_COUNTS: dict[str, tuple[str, dict[str, int]]] = {
    "robotcar-seasons": ("overcast-winter", {"train": 145, "val": 113, "test": 130}),
    "malaga-streetview": ("malaga-streetview", {"train": 249, "val": 78, "test": 111}),
}
# the segmentation fields that apply to a reused segmenter (segmentation.reuse)
REUSE_FIELDS = ("reuse", "image_size")
RETRIEVAL_VALIDATION = "RetrievalValidation"  # the callback that scores val/recall@N
# config: one fit config or a list of them, merged in order (repeated `semloc fit --config`)
_TRAINING = {"config": ((str, list), REQUIRED), "overrides": (dict, {})}
SCHEMA: dict[str, dict[str, tuple[Any, Any]]] = {
    "data": {
        "synthtown": (str, None),  # a preset generated into <out>/data ...
        "seed": (int, 0),
        "path": (str, None),  # ... or an existing dataset folder read by `format`
        "format": (str, None),
        "query_traversals": (list, None),  # the evaluated queries (all when None)
        "resplit": (bool, False),
        "split_gap_m": ((int, float), 25.0),
        "split_variant": (int, 0),
        # several variants: each cuts its own split and runs every later stage (averaged)
        "split_variants": (list, None),
        "split_by": (str, "length"),  # route length (semloc) or image count (the thesis)
        "thesis_counts": (str, None),  # a THESIS_QUERY_COUNTS key (default: from format)
    },
    "segmentation": {
        "reuse": (str, None),  # an existing SegmentationModule checkpoint: nothing trained
        "source": (str, None),  # labelled source set, relative to the data folder ...
        "source_path": (str, None),  # ... or a folder relative to the config (e.g. CamVid)
        "horizon_adjusted_source": (bool, False),  # Retrained-2: + the source, horizon moved
        # thesis Fig. 4.4: the localization images moved to the source's horizon (LD and SD)
        "adjust_localization_horizon": (bool, False),
        "query_traversals": (list, None),  # traversals to pseudo-label (all queries when None)
        "per_traversal": (int, 150),
        "min_classes": (int, 4),  # thesis selection: a picked mask shows at least this many
        # thesis: whole confident images; class_balanced: per-class confident pixels (CBST)
        "selection": (str, "thesis"),
        "keep_fraction": ((int, float), 0.5),  # class_balanced: share of each class's pixels
        "rounds": (int, 1),  # class_balanced: the student re-labels and a new one trains
        "relabel_traversals": (list, None),  # what rounds > 1 label (default: query_traversals)
        "init_from_teacher": (bool, False),  # a student starts from the model that labelled
        "label_scales": (list, [1.0]),  # input scales averaged when pseudo-labelling
        "image_size": (list, None),
        "teacher": (dict, None),  # required unless reuse
        "retrain": (dict, None),
    },
    "netvlad": {"ld": (dict, REQUIRED), "sd": (dict, REQUIRED)},
    "fusion": _TRAINING,
    "keypoint": {
        "method": (str, "sift"),
        "max_keypoints": (int, 500),
        "ratio": ((int, float), 1.0),
    },
    "hybrid": {"pairs": (dict, {"hybrid_dl": ["ld_netvlad", "sd_netvlad"]})},
    # re-ranking of the test lists by local matches (no stage when methods is empty)
    "rerank": {
        "methods": (list, []),  # single methods and hybrid names to re-rank
        "matcher": (str, "sift"),
        "k": (int, 10),
        "rule": (str, "inliers"),  # inliers, or mixed (w fitted on val)
        "semantic": ((str, list), "none"),  # none, or modes beside plain: filter static fitted
        "size": (list, [240, 320]),  # matching size (H, W)
        "max_keypoints": (int, 512),
        "geometry": (str, "homography"),
        "features": (str, "aliked"),  # lightglue's keypoints: aliked or disk
    },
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
            if isinstance(types, type):
                expected = types.__name__
            elif types == (int, float):
                expected = "a number"
            else:
                expected = " or ".join(t.__name__ for t in types)
            raise SemlocInputError(f"{name}.{field}: expected {expected}, got {value!r}")
        out[field] = value
    return out


def _training(name: str, given: Any, folder: Path, radius_m: float) -> dict:
    """A ``{config, overrides}`` training section with its fit config(s) resolved to files.

    ``config`` stays a string when given one (a list when given a list), now an absolute
    path. ``config_sha256`` covers every file the fit reads, the ``base`` files of
    ``configs/trainer/`` included, so that an edit of any of them reruns the stage.
    ``overrides`` gains the fit's callbacks with RetrievalValidation at ``radius_m``
    where the fit would otherwise pick its best epoch at another radius
    (:func:`_radius_callbacks`)."""
    section = _check_section(name, given, _TRAINING)
    given_config = section["config"]
    names = [given_config] if isinstance(given_config, str) else given_config
    if not names or not all(isinstance(n, str) for n in names):
        raise SemlocInputError(
            f"{name}.config: expected a path or a list of paths, got {given_config!r}"
        )
    paths = [(folder / n).resolve() for n in names]
    for path in paths:
        if not path.is_file():
            raise SemlocInputError(f"{name}.config: {path} not found")
    try:
        files = [file for path in paths for file in config_files(path)]
    except SemlocInputError as exc:
        raise SemlocInputError(f"{name}.config: {exc}") from None
    resolved = str(paths[0]) if isinstance(given_config, str) else [str(p) for p in paths]
    overrides = section["overrides"]
    callbacks = _radius_callbacks(_fit_callbacks(files, set(paths), overrides), radius_m)
    if callbacks is not None:
        overrides = deep_merge(overrides, {"trainer": {"callbacks": callbacks}})
    return {"config": resolved, "config_sha256": _files_digest(files), "overrides": overrides}


def _trainer_callbacks(content: Any) -> Any:
    """The ``trainer.callbacks`` of a config's content, None where it names none."""
    trainer = content.get("trainer") if isinstance(content, Mapping) else None
    return trainer.get("callbacks") if isinstance(trainer, Mapping) else None


def _fit_callbacks(
    files: list[Path], named: set[Path], overrides: Mapping
) -> tuple[list | None, bool]:
    """The callbacks list the fit ends with, as LightningCLI merges its configs (a later
    list replaces an earlier one, the section's ``overrides`` come last), and whether the
    section itself set it (a file it names, or its overrides) rather than a shared base."""
    callbacks, own = None, False
    for file in files:
        listed = _trainer_callbacks(yaml.safe_load(file.read_text()))
        if listed is not None:
            callbacks, own = listed, file.resolve() in named
    if _trainer_callbacks(overrides) is not None:
        callbacks, own = _trainer_callbacks(overrides), True
    return (callbacks if isinstance(callbacks, list) else None), own


def _radius_callbacks(fit: tuple[list | None, bool], radius_m: float) -> list | None:
    """The fit's callbacks with every RetrievalValidation at ``radius_m`` (the pipeline's
    ``evaluation.radius_m``), so that a fit keeps its best epoch by recall at the radius
    it is evaluated at (thesis Sections 4.3-4.4: at the negative threshold, 70 m, on Malaga).
    None where nothing changes: no RetrievalValidation, a radius already ``radius_m``, or
    a radius that the section's own fit config (or overrides) sets."""
    callbacks, own = fit
    validations = [
        i
        for i, callback in enumerate(callbacks or [])
        if isinstance(callback, Mapping)
        and str(callback.get("class_path", "")).endswith(RETRIEVAL_VALIDATION)
    ]
    if callbacks is None or not validations:
        return None
    radii = [(callbacks[i].get("init_args") or {}).get("radius_m") for i in validations]
    if (own and any(r is not None for r in radii)) or all(r == radius_m for r in radii):
        return None
    out = list(callbacks)
    for i in validations:
        out[i] = deep_merge(callbacks[i], {"init_args": {"radius_m": float(radius_m)}})
    return out


def _files_digest(files: list[Path]) -> str:
    """sha256 of ``files`` in order. A lone file's is its own digest, as before configs had
    bases, so that the stages of an unchanged config without ``base`` stay cached."""
    digests = [hashlib.sha256(f.read_bytes()).hexdigest() for f in files]
    if len(digests) == 1:
        return digests[0]
    return hashlib.sha256("\n".join(digests).encode()).hexdigest()


def _hybrid_pairs(pairs: Mapping) -> dict[str, dict]:
    """Each ``name: [LD, SD]`` or ``name: {inputs: [LD, SD], rule: eq3.6|linear|adaptive}``
    entry as ``{"inputs": [LD, SD], "rule": rule}`` (Eq. 3.6 by default)."""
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
        if rule not in HYBRID_RULES:
            raise SemlocInputError(
                f"hybrid.pairs.{name}.rule: one of {', '.join(HYBRID_RULES)}, got {rule!r}"
            )
        out[name] = {"inputs": list(inputs), "rule": rule}
    return out


def _check_self_training(seg: Mapping) -> None:
    """The selection settings: a known mode, a fraction in (0, 1], rounds >= 1, several
    rounds only for the class-balanced mode (a round re-labels the target's pixels), and
    ``relabel_traversals`` only where a later round reads it."""
    if seg["selection"] not in SELECTIONS:
        raise SemlocInputError(
            f"segmentation.selection: one of {', '.join(SELECTIONS)}, got {seg['selection']!r}"
        )
    if not 0.0 < seg["keep_fraction"] <= 1.0:
        raise SemlocInputError(
            f"segmentation.keep_fraction: expected a fraction in (0, 1], got {seg['keep_fraction']}"
        )
    if seg["rounds"] < 1:
        raise SemlocInputError(f"segmentation.rounds: expected >= 1, got {seg['rounds']}")
    if seg["rounds"] > 1 and seg["selection"] != "class_balanced":
        raise SemlocInputError("segmentation.rounds: several rounds need selection: class_balanced")
    if seg["relabel_traversals"] is not None and seg["rounds"] == 1:
        raise SemlocInputError(
            "segmentation.relabel_traversals: only read with rounds > 1 (got rounds: 1)"
        )


def _thesis_counts(data: Mapping) -> str | None:
    """The THESIS_QUERY_COUNTS entry the split stage compares with (thesis Section 4.2):
    ``data.thesis_counts``, else the one of ``data.format``, else none."""
    given = data["thesis_counts"]
    if given is None:
        detected = (data["format"] or "").strip().lower().replace("_", "-")
        return detected if detected in THESIS_QUERY_COUNTS else None
    if given not in THESIS_QUERY_COUNTS:
        raise SemlocInputError(
            f"data.thesis_counts: one of {', '.join(THESIS_QUERY_COUNTS)}, got {given!r}"
        )
    return given


def _check_segmentation(given: Mapping, seg: dict, folder: Path, radius_m: float) -> None:
    """The segmenter: trained by the run (teacher on the labelled source, pseudo labels,
    Retrained-1/-2; thesis Section 3.2), or with ``reuse`` an existing SegmentationModule
    checkpoint that segments every image untrained, as the thesis segmented Malaga with
    the RobotCar Retrained-2 model (Chapter 4, Malaga). A reused segmenter takes only
    REUSE_FIELDS: any training field given with it is refused, since none would be used."""
    if seg["reuse"] is not None:
        unused = [k for k in given if k not in REUSE_FIELDS and given[k] is not None]
        if unused:
            raise SemlocInputError(
                f"segmentation.{unused[0]}: not used with segmentation.reuse (nothing is "
                "trained); remove it"
            )
        checkpoint = (folder / seg["reuse"]).resolve()
        if not checkpoint.is_file():
            raise SemlocInputError(
                f"segmentation.reuse: {checkpoint} not found (a SegmentationModule checkpoint)"
            )
        seg["reuse"], seg["reuse_sha256"] = str(checkpoint), _files_digest([checkpoint])
        return
    if (seg["source"] is None) == (seg["source_path"] is None):
        raise SemlocInputError("segmentation: give exactly one of source or source_path")
    if seg["source_path"] is not None:
        seg["source_path"] = str((folder / seg["source_path"]).resolve())
    _check_self_training(seg)
    for part in ("teacher", "retrain"):
        if seg[part] is None:
            raise SemlocInputError(f"segmentation.{part}: required field missing")
        seg[part] = _training(f"segmentation.{part}", seg[part], folder, radius_m)


def _distinct_integers(name: str, given: Any) -> list[int]:
    """A non-empty list of distinct integers >= 0 (one integer stands for a list of it),
    or a one-line error naming ``name``."""
    if isinstance(given, int) and not isinstance(given, bool):
        given = [given]
    ok = (
        isinstance(given, list)
        and given
        and all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in given)
    )
    if not ok or len(set(given)) != len(given):
        raise SemlocInputError(f"{name}: expected a list of distinct integers >= 0, got {given!r}")
    return list(given)


def _seeds(given: Any) -> list[int]:
    """``seeds``: the training seeds. Each seed trains every learnt stage once
    (``seed_everything``); a run of several reports mean ± std over them (the dataset and
    its split are the same for every seed)."""
    return _distinct_integers("seeds", given)


def _split_variants(data: dict) -> None:
    """``data.split_variants``: geographically different splits (thesis Section 4.2 averages
    at least two), each cut with its own ``split_variant`` and evaluated after its own
    training; the report averages them. ``data.split_by``: cut the route into thirds by
    length (semloc, with the guard gap) or by image count (the thesis, which had no gap)."""
    if data["split_by"] not in SPLIT_BY:
        raise SemlocInputError(
            f"data.split_by: one of {', '.join(SPLIT_BY)}, got {data['split_by']!r}"
        )
    if data["split_variants"] is not None:
        data["split_variants"] = _distinct_integers("data.split_variants", data["split_variants"])


RANGES: dict[tuple[str, str], Check] = {
    ("evaluation", "k"): integer(1),
    ("evaluation", "batch_size"): integer(1),
    ("evaluation", "gallery_rows"): integer(0),
    ("evaluation", "radius_m"): FINITE_POSITIVE,
    ("data", "split_gap_m"): FINITE_NON_NEGATIVE,
    ("segmentation", "per_traversal"): integer(1),
    ("segmentation", "min_classes"): integer(1),
    ("segmentation", "label_scales"): list_of(FINITE_POSITIVE),
    ("keypoint", "max_keypoints"): integer(1),
    ("keypoint", "ratio"): (lambda v: 0 < v <= 1, "a ratio in (0, 1]"),  # NaN fails too
}
"""(section, field) -> (test, what it expects): the numeric fields whose value must lie
in a range, checked (after their types) before the first stage, so that no stage
allocates, searches or splits with a value it cannot use."""


def _check_ranges(cfg: Mapping[str, Mapping[str, Any]]) -> None:
    """Refuse the first field of :data:`RANGES` out of its range, by its dotted name."""
    for (section, field), expected in RANGES.items():
        check_fields(cfg[section], {field: expected}, prefix=f"{section}.")


def validate(raw: Mapping, folder: Path) -> dict:
    """The complete, checked config of a raw mapping whose relative paths start at ``folder``."""
    unknown = sorted(set(raw) - set(SCHEMA) - {"seeds"})
    if unknown:
        raise SemlocInputError(f"{unknown[0]}: unknown section (known: seeds, {', '.join(SCHEMA)})")
    cfg: dict[str, Any] = {
        name: _check_section(name, raw.get(name, {}), schema) for name, schema in SCHEMA.items()
    }
    cfg["seeds"] = _seeds(raw.get("seeds", [0]))
    _check_ranges(cfg)
    data = cfg["data"]
    if (data["synthtown"] is None) == (data["path"] is None):
        raise SemlocInputError("data: give exactly one of data.synthtown (a preset) or data.path")
    if data["path"] is not None:
        data["path"] = str((folder / data["path"]).resolve())
    data["thesis_counts"] = _thesis_counts(data)
    _split_variants(data)
    radius = cfg["evaluation"]["radius_m"]
    _check_segmentation(raw.get("segmentation", {}), cfg["segmentation"], folder, radius)
    for part in ("ld", "sd"):
        cfg["netvlad"][part] = _training(f"netvlad.{part}", cfg["netvlad"][part], folder, radius)
    cfg["fusion"] = _training("fusion", raw.get("fusion", {}), folder, radius)
    if cfg["keypoint"]["method"] not in ("sift", "orb"):
        raise SemlocInputError(f"keypoint.method: sift or orb, got {cfg['keypoint']['method']!r}")
    cfg["hybrid"]["pairs"] = _hybrid_pairs(cfg["hybrid"]["pairs"])
    _check_rerank(cfg)
    return cfg


def _check_rerank(cfg: dict) -> None:
    """The ``rerank`` block: methods among the single methods and the hybrids, k at most
    ``evaluation.k`` (the lists' width), every option checked by
    :meth:`~semloc.retrieval.rerank.options.RerankOptions.check`; ``semantic`` becomes a
    list of modes (empty: plain re-ranking only)."""
    rerank = cfg["rerank"]
    known = [*SINGLE_METHODS, *cfg["hybrid"]["pairs"]]
    for method in rerank["methods"]:
        if method not in known:
            raise SemlocInputError(f"rerank.methods: {method!r} is not one of {', '.join(known)}")
    modes = rerank["semantic"] if isinstance(rerank["semantic"], list) else [rerank["semantic"]]
    for mode in modes:
        if mode not in SEMANTIC_MODES:
            raise SemlocInputError(
                f"rerank.semantic: expected {', '.join(SEMANTIC_MODES)} or a list of them, "
                f"got {mode!r}"
            )
    rerank["semantic"] = [mode for mode in dict.fromkeys(modes) if mode != "none"]
    size = rerank["size"]
    options = {k: v for k, v in rerank.items() if k not in ("methods", "semantic", "size")}
    RerankOptions(**options, size=tuple(size) if isinstance(size, list) else size).check()
    if rerank["k"] > cfg["evaluation"]["k"]:
        raise SemlocInputError(
            f"rerank.k: at most evaluation.k ({cfg['evaluation']['k']}), got {rerank['k']}"
        )


# where a config names a file or folder: (section path, field)
PATH_FIELDS = (
    (("data",), "path"),
    (("segmentation",), "source_path"),
    (("segmentation",), "reuse"),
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
            if not isinstance(node, dict):
                continue
            value = node.get(field)
            if isinstance(value, str):
                node[field] = str((folder / value).resolve())
            elif isinstance(value, list):  # a training section's list of fit configs
                node[field] = [
                    str((folder / v).resolve()) if isinstance(v, str) else v for v in value
                ]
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
