"""``semloc export``, ``localize``, ``serve``, ``map build`` and ``zoo list|info|fetch``.

:func:`add_zoo_commands` adds them to the ``semloc`` parser; handlers import the heavy
modules (torch, faiss, aiohttp) only when they run. Errors are :class:`SemlocInputError`,
which the ``semloc`` entry point prints as one line (exit code 2).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from semloc.errors import SemlocInputError
from semloc.io import guard_output_file, json_text

VIZ_SUFFIXES = (".png", ".jpg", ".jpeg", ".pdf", ".svg")  # what matplotlib's Agg figure writes


def _cmd_export(args: argparse.Namespace) -> None:
    if args.localizer:
        from semloc.zoo.localizer_export import export_localizer

        missing = [f"--{n}" for n in ("segmentation", "ld", "sd", "data") if not getattr(args, n)]
        if missing:
            raise SemlocInputError(f"export --localizer needs {', '.join(missing)}")
        if args.w is not None and args.fusion_model is not None:
            raise SemlocInputError("export --localizer: give --w or --fusion-model, not both")
        out = export_localizer(
            args.segmentation,
            args.ld,
            args.sd,
            args.data,
            args.out,
            traversals=args.traversal,
            w=args.w,
            fusion_model=args.fusion_model,
            rule=args.fusion_rule,
            k=args.k,
            name=args.name,
            rerank=_rerank(args),
        )
    else:
        from semloc.zoo.export import export_checkpoint

        if args.rerank is not None:
            raise SemlocInputError("export --rerank: only with --localizer (a map to re-rank)")

        out = export_checkpoint(
            args.ckpt, args.out, name=args.name, dtype=args.dtype, onnx=args.onnx
        )
    _print_bundle(out)


def _rerank(args: argparse.Namespace):
    """The checked ``--rerank MATCHER [--rerank-k K]`` of a bundle of ``--k`` long lists."""
    from semloc.retrieval.rerank.options import cli_options

    return cli_options(args.rerank, args.rerank_k, args.k, args.k, "--k, the list length")


def _add_rerank_options(p: argparse.ArgumentParser) -> None:
    """``--rerank MATCHER [--rerank-k K]`` of the commands that write a localizer bundle."""
    p.add_argument(
        "--rerank",
        choices=["sift", "orb", "lightglue"],
        default=None,
        help="store the map's local features: the localizer re-ranks its list by inliers",
    )
    p.add_argument(
        "--rerank-k", type="positive_int", default=None, metavar="K", help="re-ranked (--k)"
    )


def _print_bundle(out: Path) -> None:
    from semloc.zoo.bundle import bundle_digest, bundle_size

    print(f"bundle {out} ({bundle_size(out) / 1e6:.2f} MB, sha256 {bundle_digest(out)})")


def _cmd_map_build(args: argparse.Namespace) -> None:
    from semloc.zoo.mapbuild import build_map

    built = build_map(
        args.out,
        ld=args.ld,
        sd=args.sd,
        segmenter=args.segmenter,
        images=args.images,
        data=args.data,
        format=args.format,
        w=args.w,
        k=args.k,
        fit_centroids=args.fit_centroids,
        name=args.name,
        rerank=_rerank(args),
    )
    for line in built.summary():
        print(line)
    _print_bundle(built.path)


def _print_table(name: str, result) -> None:
    from rich.console import Console
    from rich.table import Table

    view = Table(title=f"{name}: {result.lat:.7f}, {result.lon:.7f}")
    reranked = result.verified is not None
    for col in ("rank", "path", "lat", "lon", "distance", *(["inliers"] if reranked else [])):
        view.add_column(col)
    for rank, m in enumerate(result.matches, 1):
        cells = [str(rank), m.path, f"{m.lat:.7f}", f"{m.lon:.7f}", f"{m.distance:.4f}"]
        view.add_row(*cells, *([str(m.inliers)] if m.inliers is not None else []))
    Console().print(view)


def _cmd_localize(args: argparse.Namespace) -> None:
    from semloc.zoo.localizer import Localizer
    from semloc.zoo.preprocess import image_arrays

    if args.viz:
        guard_output_file(args.viz, VIZ_SUFFIXES, "--viz (a figure)")
    localizer = Localizer.load(args.bundle)
    results = localizer.localize_many(args.images, k=args.k)  # read batch by batch
    if args.viz:
        from semloc.zoo.viz import draw_localizations

        queries = [image_arrays(path, "rgb")[0] for path in args.images]  # the figure's
        names = [Path(p).name for p in args.images]
        draw_localizations(localizer, queries, results, names, args.viz)
    if args.json:
        found = [r.as_dict() for r in results]
        print(json_text(found[0] if len(found) == 1 else found, indent=2))
        return
    for path, result in zip(args.images, results, strict=True):
        _print_table(path, result)


def _cmd_serve(args: argparse.Namespace) -> None:
    from semloc.zoo.serve import serve

    serve(
        args.bundle,
        host=args.host,
        port=args.port,
        max_mb=args.max_mb,
        path_root=args.path_root,
        body_timeout_s=args.body_timeout,
    )


def _cmd_zoo_list(args: argparse.Namespace) -> None:
    from semloc.zoo.cards import list_cards

    cards = [card.summary() for card in list_cards(args.zoo)]
    if args.json:
        print(json_text(cards, indent=2))
        return
    from rich.console import Console
    from rich.table import Table

    view = Table(title="semloc model zoo")
    for col in ("name", "task", "size", "where", "sha256"):
        view.add_column(col)
    for c in cards:
        where = c["bundle"] or c["weights"].get("url") or "missing (see semloc zoo fetch)"
        view.add_row(c["name"], c["task"], f"{c['size'] / 1e6:.2f} MB", where, c["sha256"][:16])
    Console().print(view)


def _cmd_zoo_info(args: argparse.Namespace) -> None:
    from semloc.zoo.cards import find_card

    print(find_card(args.name, args.zoo).path.read_text(encoding="utf-8"), end="")


def _cmd_zoo_fetch(args: argparse.Namespace) -> None:
    from semloc.zoo.cards import fetch

    print(fetch(args.name, args.zoo, timeout=args.timeout))


def _add_map_commands(sub, parser_class: type[argparse.ArgumentParser]) -> None:
    """``semloc map build``: a localizer bundle from geo-tagged images, without training."""
    group = sub.add_parser("map", help="prior maps from your own geo-tagged images")
    msub = group.add_subparsers(dest="map_command", required=True, parser_class=parser_class)
    p = msub.add_parser("build", help="a localizer bundle from geo-tagged images (no training)")
    images = p.add_mutually_exclusive_group(required=True)
    images.add_argument(
        "--images", help="photo folder: positions from a CSV in it, '@'-named files or EXIF GPS"
    )
    images.add_argument("--data", help="a dataset of any reader: its database rows are the map")
    p.add_argument("--format", default=None, help="--data: its reader (default: detected)")
    p.add_argument("--ld", required=True, help="LD (RGB NetVLAD) card or bundle")
    p.add_argument("--sd", required=True, help="SD (segmentation NetVLAD) card or bundle")
    p.add_argument("--segmenter", required=True, help="segmentation card or bundle")
    p.add_argument("--out", required=True, help="bundle folder (replaced if it is a bundle)")
    p.add_argument("--w", type="fraction", default=None, help="Eq. 3.6 W (default 0.1, thesis)")
    p.add_argument(
        "--k", type="positive_int", default=10, help="fused list length (< the map's images)"
    )
    p.add_argument(
        "--fit-centroids",
        action="store_true",
        help="refit the NetVLAD centroids on the map (K lowered to what it supports)",
    )
    p.add_argument("--name", default=None, help="bundle name (default: the folder name)")
    _add_rerank_options(p)
    p.set_defaults(func=_cmd_map_build)


def add_zoo_commands(sub, parser_class: type[argparse.ArgumentParser]) -> None:
    """Add ``export``, ``localize``, ``serve``, ``map build`` and ``zoo list|info|fetch`` to
    the subparsers ``sub``.

    Numeric options name their argument type (``type="positive_int"``): ``semloc.cli``
    registers these range-checked types with its parsers (a lower layer cannot import it)."""
    p = sub.add_parser("export", help="write a zoo bundle: a trained model or a full localizer")
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--ckpt", help="checkpoint of a place-recognition/segmentation/fusion fit")
    what.add_argument("--localizer", action="store_true", help="bundle a full localizer")
    p.add_argument("--out", required=True, help="bundle folder (replaced if it is a bundle)")
    p.add_argument("--name", default=None, help="bundle name (default: the folder name)")
    p.add_argument("--dtype", choices=["float32", "float16"], default="float32")
    p.add_argument("--onnx", action="store_true", help="also write model.onnx (extra [onnx])")
    p.add_argument("--segmentation", help="--localizer: segmentation bundle or card name")
    p.add_argument("--ld", help="--localizer: LD (RGB NetVLAD) bundle or card name")
    p.add_argument("--sd", help="--localizer: SD (segmentation NetVLAD) bundle or card name")
    p.add_argument("--data", help="--localizer: dataset of the prior map (any reader)")
    p.add_argument("--traversal", nargs="+", default=None, help="map traversals (default: all)")
    p.add_argument("--w", type="fraction", default=None, help="Eq. 3.6 W (default: chosen on val)")
    p.add_argument("--fusion-model", default=None, help="feature-level fusion bundle instead")
    p.add_argument(
        "--fusion-rule",
        choices=["eq3.6", "adaptive"],
        default="eq3.6",
        help="decision-level rule: Eq. 3.6 with one W, or a W per query (fitted on val)",
    )
    p.add_argument("--k", type="positive_int", default=10, help="length of the fused top-K lists")
    _add_rerank_options(p)
    p.set_defaults(func=_cmd_export)

    p = sub.add_parser("localize", help="where were these images taken? (a localizer bundle)")
    p.add_argument("--bundle", required=True, help="localizer bundle folder or card name")
    p.add_argument("images", nargs="+", metavar="IMAGE")
    p.add_argument("--json", action="store_true", help="print JSON (a list for several images)")
    p.add_argument("--viz", default=None, help="PNG of each query beside its top matches")
    p.add_argument(
        "--k", type="positive_int", default=5, help="matches to report (<= the bundle's K)"
    )
    p.set_defaults(func=_cmd_localize)

    p = sub.add_parser("serve", help="a warm HTTP localization service over one localizer bundle")
    p.add_argument("--bundle", required=True, help="localizer bundle folder or card name")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on")
    p.add_argument("--port", type="non_negative_int", default=8765, help="0: pick a free port")
    p.add_argument(
        "--max-mb", type="positive_float", default=20.0, help="largest request body (413 above)"
    )
    p.add_argument(
        "--body-timeout",
        type="positive_float",
        default=10.0,
        help="seconds a client has to send its whole request body (408 after)",
    )
    p.add_argument(
        "--path-root",
        default=None,
        help='allow the JSON form {"path": ...} for images under this folder (off by default)',
    )
    p.set_defaults(func=_cmd_serve)

    _add_map_commands(sub, parser_class)

    zoo = sub.add_parser("zoo", help="the model zoo: cards and their bundles")
    zsub = zoo.add_subparsers(dest="zoo_command", required=True, parser_class=parser_class)
    p = zsub.add_parser("list", help="name, task, size, sha256 and metrics of every card")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_zoo_list)
    p = zsub.add_parser("info", help="print a model card")
    p.add_argument("name")
    p.set_defaults(func=_cmd_zoo_info)
    p = zsub.add_parser("fetch", help="verify a model's bundle; download URL cards' bundles")
    p.add_argument("name")
    p.add_argument(
        "--timeout", type="positive_float", default=10.0, help="network timeout in seconds"
    )
    p.set_defaults(func=_cmd_zoo_fetch)
    for p in zsub.choices.values():
        p.add_argument(
            "--zoo",
            default=None,
            help="cards folder (default: $SEMLOC_ZOO, else the packaged cards)",
        )
