"""The ``semloc`` command line.

Every command validates its inputs before doing work. A user error
(:class:`SemlocInputError`, a bad argument) prints one line to stderr and exits
with code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn, TypeVar

from semloc import verbosity
from semloc.errors import SemlocInputError
from semloc.fit.lightning_cli import LIGHTNING_COMMANDS, run_lightning_cli
from semloc.io import NO_SPACE_ERRNOS, claim_output_dir, ensure_writable_dir, json_text, no_space
from semloc.signals import Interrupted

USER_ERROR = 2
VERBOSE_FLAG = "--verbose"
STORES_FOLDER = "a folder of descriptor stores"
INDEX_KINDS = ("flat", "hnsw", "ivfpq", "ivfsq8", "ivfflat")
"""semloc.retrieval.index.KINDS, spelled out: importing faiss to build the parser would slow
every command (tests/test_index.py checks that the two agree)."""
_T = TypeVar("_T")


def _ranged(
    convert: Callable[[str], _T], expected: str, ok: Callable[[_T], bool]
) -> Callable[[str], _T]:
    """An argparse type: ``convert(text)`` when it passes ``ok``, else the parser's one-line
    error ``argument --X: expected <expected>, got '<text>'`` (exit 2). Checked before any
    command starts, so no bad value reaches an allocation or a file."""

    def parse(text: str) -> _T:
        try:
            value = convert(text)
        except ValueError:
            value = None
        if value is None or not ok(value):
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
        return value

    return parse


positive_int = _ranged(int, "an integer >= 1", lambda v: v >= 1)
non_negative_int = _ranged(int, "an integer >= 0", lambda v: v >= 0)
non_negative_float = _ranged(float, "a finite number >= 0", lambda v: math.isfinite(v) and v >= 0)
positive_float = _ranged(float, "a finite number > 0", lambda v: math.isfinite(v) and v > 0)
fraction = _ranged(float, "a number in [0, 1]", lambda v: 0.0 <= v <= 1.0)  # NaN fails too


def int_params(text: str) -> dict[str, int]:
    """``name=value,name=value`` with integer values (faiss index parameters); the names
    are checked by the command that uses them."""
    params = {}
    for item in text.split(","):
        name, sep, value = item.partition("=")
        try:
            params[name.strip()] = int(value)
        except ValueError:
            sep = ""
        if not sep or not name.strip():
            raise argparse.ArgumentTypeError(
                f"expected name=integer[,name=integer...], got {text!r}"
            )
    return params


def workers(text: str) -> int | str:
    """``auto`` or an integer >= 0: DataLoader worker processes (semloc.data.loading)."""
    if text == "auto":
        return text
    if not text.isdigit():
        raise argparse.ArgumentTypeError(f"expected auto or an integer >= 0, got {text!r}")
    return int(text)


# by name, for the commands of lower layers that cannot import this module (semloc.zoo.cli)
ARGUMENT_TYPES = {
    "positive_int": positive_int,
    "non_negative_int": non_negative_int,
    "non_negative_float": non_negative_float,
    "positive_float": positive_float,
    "fraction": fraction,
}


class _Parser(argparse.ArgumentParser):
    """The parser of every ``semloc`` (sub)command: errors are one line, and the argument
    types of :data:`ARGUMENT_TYPES` can be named (``type="positive_int"``)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        for name, kind in ARGUMENT_TYPES.items():
            self.register("type", name, kind)

    def error(self, message: str) -> NoReturn:  # one line, exit 2 (argparse prints usage too)
        raise SemlocInputError(f"{self.prog}: {message}")


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--size expects WxH, e.g. 160x120, got {text!r}"
        ) from None
    if not (16 <= w <= 1920 and 16 <= h <= 1080):
        raise argparse.ArgumentTypeError(f"--size {text}: sides must be in 16..1920 x 16..1080")
    return w, h


def _cmd_data_synthtown(args: argparse.Namespace) -> None:
    from semloc.data.synthtown import generate

    out = ensure_writable_dir(Path(args.out))
    table = generate(args.preset, out, seed=args.seed, size=args.size)
    print(f"SynthTown {args.preset!r} (seed {args.seed}): {len(table)} images in {out}")


def _cmd_data_camvid_c(args: argparse.Namespace) -> None:
    from semloc.data.camvid_c import CONDITIONS, build_camvid_c

    conditions = tuple(args.conditions or CONDITIONS)
    out = build_camvid_c(args.camvid, args.out, seed=args.seed, conditions=conditions)
    print(f"CamVid-C ({', '.join(conditions)}; seed {args.seed}) in {out}")


def _cmd_data_info(args: argparse.Namespace) -> None:
    from semloc.data.readers import read_dataset, resolve_format

    fmt = resolve_format(args.path, args.format)
    table = read_dataset(args.path, format=fmt)
    info: dict[str, Any] = {
        "source": table.source,
        "format": fmt,
        "images": len(table),
        "has_positions": table.has_positions,
        "traversals": table.counts(),
    }
    if args.json:
        print(json_text(info, indent=2))
        return
    from rich.console import Console
    from rich.table import Table

    view = Table(title=f"{table.source} ({fmt}): {len(table)} images")
    for col in ("traversal", "database", "query", "splits (split/role: n)"):
        view.add_column(col)
    for trav, c in info["traversals"].items():
        splits = ", ".join(f"{k}: {v}" for k, v in c.get("splits", {}).items())
        view.add_row(trav, str(c.get("database", "")), str(c.get("query", "")), splits)
    Console().print(view)


def _cmd_data_split(args: argparse.Namespace) -> None:
    from semloc.data.splits import assign_geographic_splits, split_summary
    from semloc.data.table import GeoImageTable

    table = GeoImageTable.load(args.path)
    table = assign_geographic_splits(table, gap_m=args.gap, variant=args.variant, by=args.by)
    table.save(Path(table.source))
    print(json_text(split_summary(table)))


def _add_data_commands(sub) -> None:
    """``semloc data synthtown|camvid-c|info|split``."""
    from semloc.data.synthtown import PRESET_NAMES

    data = sub.add_parser("data", help="generate and inspect datasets")
    dsub = data.add_subparsers(dest="data_command", required=True, parser_class=_Parser)
    p = dsub.add_parser("synthtown", help="generate the SynthTown procedural dataset")
    p.add_argument("--preset", choices=PRESET_NAMES, default="small")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--size", type=_size, default=None, help="image size WxH (default: preset)")
    p.set_defaults(func=_cmd_data_synthtown)
    p = dsub.add_parser("camvid-c", help="CamVid test under fixed adverse conditions")
    p.add_argument("--camvid", required=True, help="a CamVid folder (test/, testannot/)")
    p.add_argument("--out", required=True, help="a new or empty folder (one per condition)")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument(
        "--conditions", nargs="+", default=None, help="night dusk fog rain snow (default: all)"
    )
    p.set_defaults(func=_cmd_data_camvid_c)
    p = dsub.add_parser("info", help="counts per traversal / role / split of a dataset")
    p.add_argument("path", help="dataset folder or manifest.csv")
    p.add_argument("--format", default=None, help="reader name (default: detect)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_cmd_data_info)
    p = dsub.add_parser("split", help="(re)assign geographic train/val/test splits in place")
    p.add_argument("path", help="folder with manifest.csv")
    p.add_argument(
        "--gap", type=non_negative_float, default=25.0, help="guard gap in metres (>= TNS)"
    )
    p.add_argument("--variant", type=non_negative_int, default=0)
    p.add_argument(
        "--by",
        default="length",
        help="cut thirds by route length (default) or by image count ('images', the thesis)",
    )
    p.set_defaults(func=_cmd_data_split)


def _cmd_evaluate(args: argparse.Namespace) -> None:
    from semloc.evaluation import run_evaluation

    report = run_evaluation(
        Path(args.data),
        args.methods,
        Path(args.out),
        format=args.format,
        split=args.split,
        segmenter=args.segmenter,
        hybrid_pairs=args.hybrid or [],
        fuse=args.fuse,
        w=args.w,
        seed=args.seed,
        rerank=args.rerank,
        rerank_k=args.rerank_k,
        rerank_semantic=args.rerank_semantic,
    )
    print(f"report: {report}")


def _add_evaluate_command(sub) -> None:
    """``semloc evaluate``."""
    from semloc.descriptors.baselines import BASELINES

    p = sub.add_parser("evaluate", help="evaluate baselines and zoo models; write a report")
    p.add_argument("--data", required=True, help="dataset folder (any reader)")
    p.add_argument("--format", default=None, help="dataset format (detected when omitted)")
    p.add_argument(
        "--methods",
        nargs="+",
        default=sorted(BASELINES),
        metavar="METHOD",
        help=f"baselines ({', '.join(sorted(BASELINES))}), checkpoints, zoo cards or bundles; "
        "SEGMENTER+SD: an SD model on that segmenter's masks",
    )
    p.add_argument(
        "--segmenter", default=None, help="zoo card or bundle labelling SD models' input"
    )
    p.add_argument(
        "--hybrid",
        nargs=2,
        action="append",
        metavar=("LD", "SD"),
        help="fuse two methods (repeatable); W chosen on validation queries that are not scored",
    )
    p.add_argument(
        "--fuse",
        choices=["eq36", "eq3.6", "linear", "adaptive"],
        default=None,
        help="the hybrids' rule: Eq. 3.6 (default), linear, or a W per query (adaptive); "
        "without --hybrid, fuses the two learnt --methods (LD first, SD second)",
    )
    p.add_argument("--w", type=float, default=None, help="a fixed W instead of choosing it")
    p.add_argument("--seed", type=non_negative_int, default=0, help="seed of the validation half")
    p.add_argument(
        "--rerank",
        choices=["sift", "orb", "lightglue"],
        default=None,
        help="also each method with its top-k re-ranked by local matches (MAGSAC inliers)",
    )
    p.add_argument(
        "--rerank-k", type=int, default=None, metavar="K", help="candidates re-ranked (10)"
    )
    p.add_argument(
        "--rerank-semantic",
        choices=["filter", "static", "fitted"],
        default=None,
        help="also semantic re-ranking: matches on sky and transient classes dropped, "
        "disagreeing classes rejected, classes weighted (masks: --segmenter, else the "
        "dataset's label maps)",
    )
    p.add_argument("--split", choices=["train", "val", "test"], default=None)
    p.add_argument("--out", required=True, help="report folder")
    p.set_defaults(func=_cmd_evaluate)


def _cmd_extract(args: argparse.Namespace) -> None:
    if args.merge:
        from semloc.descriptors.shards import merge_shards

        for store in merge_shards(args.merge, claim_output_dir(args.out, STORES_FOLDER)):
            print(store)
        return
    if not (args.ckpt and args.data):
        raise SemlocInputError("extract needs --ckpt and --data (or --merge SHARD_DIR...)")
    from semloc.descriptors.shards import Shard
    from semloc.models.checkpoint import read_checkpoint
    from semloc.tasks.extract import extract_store

    shard = Shard.parse(args.shard) if args.shard else None
    if args.precision == "bf16":  # refused before any output where the CPU emulates it
        import torch

        from semloc.models.inference import check_precision

        check_precision(
            args.precision, torch.device("cuda" if torch.cuda.is_available() else "cpu")
        )
    read_checkpoint(Path(args.ckpt), mmap=True)  # a bad checkpoint creates no output folder
    out = claim_output_dir(args.out, STORES_FOLDER)
    stores = extract_store(
        args.ckpt,
        args.data,
        out,
        traversal=args.traversal,
        split=args.split,
        role=args.role,
        batch_size=args.batch_size,
        precision=args.precision,
        num_workers=args.num_workers,
        shard=shard,
    )
    for store in stores:
        print(store)


def _add_extract_command(sub) -> None:
    """``semloc extract``."""
    p = sub.add_parser("extract", help="descriptor stores of a trained model, one per traversal")
    p.add_argument("--ckpt", help="checkpoint of a PlaceRecognitionModule")
    p.add_argument("--data", help="dataset folder (any reader)")
    p.add_argument("--out", required=True, help="folder of the stores")
    p.add_argument("--shard", default=None, help="i/N: describe the i-th of N slices only")
    p.add_argument(
        "--merge", nargs="+", default=None, metavar="DIR", help="merge the shards in these folders"
    )
    p.add_argument("--traversal", default=None)
    p.add_argument("--split", choices=["train", "val", "test"], default=None)
    p.add_argument("--role", choices=["database", "query"], default=None)
    p.add_argument("--batch-size", type=positive_int, default=32)
    p.add_argument(
        "--precision",
        choices=["fp32", "bf16"],
        default="fp32",
        help="fp32: the training numbers; bf16: autocast, only on CUDA or a CPU with native "
        "bf16 (AMX, AVX512-BF16; refused elsewhere, where it is emulated and far slower); "
        "it moves descriptors",
    )
    p.add_argument(
        "--num-workers",
        type=workers,
        default="auto",
        help="image-decoding worker processes (auto: none on 2 cores, half the cores above)",
    )
    p.set_defaults(func=_cmd_extract)


def _cmd_pca(args: argparse.Namespace) -> None:
    from semloc.models.checkpoint import read_checkpoint
    from semloc.tasks.place_recognition import PlaceRecognitionModule
    from semloc.tasks.projection import add_pca

    read_checkpoint(Path(args.ckpt))  # tensors and plain values only, before Lightning reads it
    # before add_pca embeds the training images: a PCA has at most as many dimensions as
    # its input (add_pca loads the checkpoint again; a second read of one file is cheap)
    module = PlaceRecognitionModule.load_from_checkpoint(args.ckpt, map_location="cpu")
    input_dim = module.net.aggregator_dim
    if args.dim > input_dim:
        raise SemlocInputError(
            f"--dim {args.dim}: above the {input_dim}-d {module.net.aggregator_name} "
            f"descriptors of {args.ckpt}"
        )
    print(add_pca(args.ckpt, args.out, args.dim, whiten=not args.no_whiten, data=args.data))


def _add_pca_command(sub) -> None:
    """``semloc pca``."""
    p = sub.add_parser("pca", help="add a PCA(+whitening) projection to a NetVLAD checkpoint")
    p.add_argument("--ckpt", required=True, help="trained PlaceRecognitionModule checkpoint")
    p.add_argument(
        "--dim", type=positive_int, required=True, help="output dimension (thesis: 16384)"
    )
    p.add_argument("--out", required=True, help="new checkpoint with the projection")
    p.add_argument("--no-whiten", action="store_true", help="plain PCA, no whitening")
    p.add_argument("--data", default=None, help="dataset (default: the one trained on)")
    p.set_defaults(func=_cmd_pca)


def _cmd_segment_predict(args: argparse.Namespace) -> None:
    from semloc.weak import predict_masks

    out = ensure_writable_dir(Path(args.out))
    table = predict_masks(
        args.ckpt, args.data, out, traversals=args.traversal, batch_size=args.batch_size
    )
    print(f"{len(table)} rows, masks in {out}")


def _cmd_segment_select(args: argparse.Namespace) -> None:
    from semloc.weak import select_pseudo_labels

    out = ensure_writable_dir(Path(args.out))
    training, localization = select_pseudo_labels(
        args.predicted, out, per_traversal=args.per_traversal, traversals=args.traversal
    )
    print(
        f"{len(training)} pseudo-labelled images in {out}; localization table without them: "
        f"{out / 'localization'} ({len(localization)} rows)"
    )


def _cmd_segment_adjust_horizon(args: argparse.Namespace) -> None:
    from semloc.data.readers import read_dataset
    from semloc.weak import adjust_dataset, table_horizon

    target = args.target_horizon
    if target is None:
        target = table_horizon(read_dataset(args.target), max_images=200)
    out = ensure_writable_dir(Path(args.out))
    table = adjust_dataset(args.source, target, out, mode=args.mode)
    print(f"{len(table)} images adjusted to horizon {target:.3f} in {out}")


def _cmd_segment_retrain2(args: argparse.Namespace) -> None:
    from semloc.weak import build_retrain2

    out = ensure_writable_dir(Path(args.out))
    table = build_retrain2(args.retrain1, args.adjusted, out)
    print(f"{len(table)} images in the Retrained-2 set {out}")


def _add_segment_commands(sub) -> None:
    """`semloc segment predict|select|adjust-horizon|retrain2` (thesis Section 3.2)."""
    seg = sub.add_parser("segment", help="weakly supervised segmentation (pseudo-labels)")
    ssub = seg.add_subparsers(dest="segment_command", required=True, parser_class=_Parser)
    p = ssub.add_parser("predict", help="label + colour-coded masks and confidence per image")
    p.add_argument("--ckpt", required=True, help="SegmentationModule checkpoint")
    p.add_argument("--data", required=True, help="dataset folder (any reader)")
    p.add_argument("--out", required=True)
    p.add_argument("--traversal", nargs="+", default=None, help="only these traversals")
    p.add_argument("--batch-size", type=positive_int, default=8)
    p.set_defaults(func=_cmd_segment_predict)
    p = ssub.add_parser("select", help="best pseudo-labelled images per traversal (Retrained-1)")
    p.add_argument("--predicted", required=True, help="output folder of `segment predict`")
    p.add_argument("--out", required=True)
    p.add_argument("--per-traversal", type=positive_int, default=150)
    p.add_argument("--traversal", nargs="+", default=None, help="only these traversals")
    p.set_defaults(func=_cmd_segment_select)
    p = ssub.add_parser("adjust-horizon", help="move labelled source images to a target horizon")
    p.add_argument("--source", required=True, help="labelled source dataset (e.g. CamVid)")
    p.add_argument("--out", required=True)
    target = p.add_mutually_exclusive_group(required=True)
    target.add_argument("--target-horizon", type=fraction, help="horizon row / image height")
    target.add_argument("--target", help="labelled dataset whose horizon is estimated")
    p.add_argument("--mode", choices=["pad", "crop"], default="pad")
    p.set_defaults(func=_cmd_segment_adjust_horizon)
    p = ssub.add_parser("retrain2", help="pseudo-labels + horizon-adjusted source (Retrained-2)")
    p.add_argument("--retrain1", required=True, help="output folder of `segment select`")
    p.add_argument("--adjusted", required=True, help="output folder of `adjust-horizon`")
    p.add_argument("--out", required=True)
    p.set_defaults(func=_cmd_segment_retrain2)


def _cmd_index_build(args: argparse.Namespace) -> None:
    from semloc.data.descriptor_store import DescriptorStore
    from semloc.io import guard_output
    from semloc.retrieval.index import INDEX_FOLDER, SIDECAR_FILE, build_index

    out = guard_output(args.out, SIDECAR_FILE, INDEX_FOLDER)  # before the build (save checks too)
    ensure_writable_dir(out.parent)
    store = DescriptorStore.open(args.store)
    index = build_index(store, kind=args.kind, pca_dim=args.pca_dim, **args.params)
    index.save(out)
    print(f"{args.kind} index of {len(index)} descriptors ({index.dim}-d): {out}")


def _cmd_index_search(args: argparse.Namespace) -> None:
    from semloc.data.descriptor_store import DescriptorStore
    from semloc.io import guard_output_file, write_json_atomic
    from semloc.retrieval.index import DescriptorIndex

    guard_output_file(args.out, (".json",), "the results file")
    index = DescriptorIndex.load(args.index, mmap=args.mmap)
    index.set_search_params(**args.params)
    queries = DescriptorStore.open(args.queries)
    found = index.search_store(queries, k=args.k)
    # the thesis's k x m neighbour and distance matrices (one column per query)
    write_json_atomic(
        args.out,
        {
            "queries": queries.paths,
            "database": index.meta["paths"],
            "indices_k_by_m": found.indices.T.tolist(),
            # null where an approximate index found fewer than k neighbours (index -1):
            # JSON has no infinity
            "distances_k_by_m": [
                [d if math.isfinite(d) else None for d in row] for row in found.distances.T.tolist()
            ],
        },
    )
    print(f"top-{args.k} of {len(queries)} queries: {args.out}")


def _add_index_commands(sub) -> None:
    """`semloc index build|search` over descriptor stores (faiss)."""
    idx = sub.add_parser("index", help="faiss indexes of descriptor stores")
    isub = idx.add_subparsers(dest="index_command", required=True, parser_class=_Parser)
    p = isub.add_parser("build", help="index a database descriptor store")
    p.add_argument("--store", required=True, help="database store (.npy + .json)")
    p.add_argument("--out", required=True, help="index folder")
    p.add_argument("--kind", choices=INDEX_KINDS, default="flat")
    p.add_argument("--pca-dim", type=positive_int, default=None)
    p.add_argument(
        "--params",
        type=int_params,
        default={},
        help="index parameters, e.g. nlist=1000,m=32,refine=10,nprobe=16 (docs/retrieval.md)",
    )
    p.set_defaults(func=_cmd_index_build)
    p = isub.add_parser("search", help="search a query store; writes k x m matrices as JSON")
    p.add_argument("--index", required=True, help="index folder")
    p.add_argument("--queries", required=True, help="query store of the same model")
    p.add_argument("--k", type=positive_int, default=10)
    p.add_argument(
        "--params",
        type=int_params,
        default={},
        help="query-time parameters: efSearch (hnsw), nprobe (ivf*), refine (ivfpq)",
    )
    p.add_argument(
        "--mmap", action="store_true", help="memory-map the index instead of reading it to RAM"
    )
    p.add_argument("--out", required=True, help="JSON file of the results")
    p.set_defaults(func=_cmd_index_search)


def _cmd_pipeline(args: argparse.Namespace) -> None:
    from semloc.pipeline import run_pipeline

    out = Path(args.out)  # claimed by run_pipeline once the config is checked
    records = run_pipeline(args.config, out, quick=args.quick, force=args.force)
    skipped = sum(r["skipped"] for r in records.values())
    print(f"{len(records)} stages ({skipped} unchanged and skipped)")
    print(f"report: {records['report']['outputs']['report']}")


def _add_pipeline_command(sub) -> None:
    """``semloc pipeline``."""
    p = sub.add_parser("pipeline", help="every stage, data to report, with cached artifacts")
    p.add_argument("--config", required=True, help="configs/pipeline/<dataset>.yaml")
    p.add_argument("--out", required=True, help="run folder (stages, report.md, report.json)")
    p.add_argument("--quick", action="store_true", help="merge the config's CI-sized `quick`")
    p.add_argument(
        "--force", nargs="+", default=[], metavar="STAGE", help="rerun these stages (or all)"
    )
    p.set_defaults(func=_cmd_pipeline)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every ``semloc`` subcommand, one ``_add_<group>`` each."""
    from semloc.zoo.cli import add_zoo_commands  # export, localize, map, serve, zoo

    parser = _Parser(
        prog="semloc",
        description=__doc__.splitlines()[0],
        epilog="training: semloc fit|validate|test|predict --config CONFIG.yaml (LightningCLI)",
    )
    parser.add_argument(
        VERBOSE_FLAG,
        action="store_true",
        help="show third-party output too (Lightning's, faiss's); also SEMLOC_LOG=debug",
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _add_data_commands(sub)
    _add_evaluate_command(sub)
    _add_extract_command(sub)
    _add_pca_command(sub)
    _add_segment_commands(sub)
    _add_index_commands(sub)
    add_zoo_commands(sub, _Parser)
    _add_pipeline_command(sub)
    return parser


def _reader_gone() -> int:
    """Exit code 141 (as a command killed by SIGPIPE) for a stdout whose reader went away,
    without a traceback: stdout is pointed at /dev/null so that the interpreter's last
    flush of what is still buffered cannot fail again at exit (the idiom of the Python
    documentation, "Note on SIGPIPE")."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    return 128 + signal.SIGPIPE


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``semloc`` console script; returns the exit code.

    A fit (``semloc fit``, a pipeline's training stage) stopped by SIGTERM or SIGINT saves
    ``last.ckpt`` and ends with one line and exit code 143 / 130; SIGINT elsewhere
    exits 130 too. A full disk is one line naming the path and the free space, exit 2.
    ``--verbose`` anywhere shows third-party output (:mod:`semloc.verbosity`). A reader
    that closes stdout early (``semloc data info --json | head -1``) ends the command
    quietly (:func:`_reader_gone`)."""
    words = list(sys.argv[1:] if argv is None else argv)
    verbose = VERBOSE_FLAG in words  # anywhere on the line, for every command
    if verbose:
        words = [w for w in words if w != VERBOSE_FLAG]
        if argv is None:  # argparse and LightningCLI read sys.argv themselves
            sys.argv = [sys.argv[0], *words]
        else:
            argv = words
    verbosity.set_verbose(verbose)
    try:
        if words and words[0] in LIGHTNING_COMMANDS:
            run_lightning_cli(None if argv is None else words)
            return 0
        args = build_parser().parse_args(argv)
        args.func(args)
        sys.stdout.flush()  # a closed pipe fails here, not at exit, where it would be a warning
    except BrokenPipeError:
        return _reader_gone()
    except SemlocInputError as exc:
        print(f"semloc: error: {exc}", file=sys.stderr)
        return USER_ERROR
    except OSError as exc:  # a full disk met outside semloc's own writers (Lightning's logs)
        if exc.errno not in NO_SPACE_ERRNOS:
            raise
        print(f"semloc: error: {no_space(exc.filename or '.')}", file=sys.stderr)
        return USER_ERROR
    except Interrupted as exc:
        print(f"semloc: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("semloc: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
