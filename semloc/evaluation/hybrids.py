"""Hybrids of any two methods in ``semloc evaluate``: W chosen on validation queries that
are never scored.

Where the validation queries come from:

* ``--split S`` (not ``val``) on a dataset with a ``val`` split: the ``val`` split's
  queries against its own database, ranked by the same methods;
* otherwise (no split asked, or a dataset without one, e.g. explicit-ground-truth sets): a
  seeded random half of the evaluated queries; every method, inputs and hybrids alike, is
  then scored on the other half only, so the report compares them on the same queries.

Each hybrid is chosen with ``fallback`` on (:func:`~semloc.retrieval.list_fusion.choice.
choose_hybrid`): one that does not beat its better input on the validation queries is
that input, and the report says which.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError
from semloc.retrieval.list_fusion.adaptive import HYBRID_RULES
from semloc.retrieval.list_fusion.choice import choose_hybrid
from semloc.retrieval.scoring import TableDescriber, rank_methods
from semloc.retrieval.search import SearchResult

FUSED_K = 10  # candidates of each list fused (the thesis's k)
RULE_ALIASES = {"eq36": "eq3.6"}


@dataclass(frozen=True)
class HybridRequest:
    """A hybrid asked for: LD and SD method names, the rule, and a fixed W or None."""

    ld: str
    sd: str
    rule: str = "eq3.6"
    w: float | None = None

    @property
    def name(self) -> str:
        return f"{self.rule}({self.ld} + {self.sd})"


def hybrid_requests(
    pairs: Sequence[Sequence[str]], rule: str, w: float | None
) -> list[HybridRequest]:
    """The requests of ``--hybrid LD SD`` pairs, ``--fuse RULE`` and ``--w W``, checked: a
    ``W`` without a pair to fuse is refused, not ignored."""
    if w is not None and not pairs:
        raise SemlocInputError(
            f"--w {w}: the weight of a hybrid, but there is none; add --hybrid LD SD (or --fuse)"
        )
    rule = RULE_ALIASES.get(rule, rule)
    if rule not in HYBRID_RULES:
        raise SemlocInputError(f"--fuse: one of eq36, {', '.join(HYBRID_RULES)}; got {rule!r}")
    if w is not None and (rule == "adaptive" or not 0.0 <= w <= 1.0):
        raise SemlocInputError(f"--w: a weight in [0, 1] for eq36 or linear, got {w} ({rule})")
    return [HybridRequest(ld, sd, rule, w) for ld, sd in pairs]


@dataclass
class ValidationQueries:
    """Ranked lists of the validation queries, their tables, and which evaluated queries
    are scored (all of them, or the half not used for validation)."""

    ranked: dict[str, SearchResult]
    queries: GeoImageTable
    database: GeoImageTable
    scored: np.ndarray
    source: str


def _rows(result: SearchResult, mask: np.ndarray) -> SearchResult:
    return SearchResult(result.indices[mask], result.distances[mask])


def validation_queries(
    table: GeoImageTable,
    split: str | None,
    ranked: Mapping[str, SearchResult],
    database: GeoImageTable,
    queries: GeoImageTable,
    methods: Sequence[str],
    describers: Mapping[str, TableDescriber] | None,
    seed: int,
) -> ValidationQueries:
    """The validation queries of the module docstring, ranked by ``methods``;
    ``ranked`` holds the lists of the evaluated ``queries`` against ``database``."""
    everything = np.ones(len(queries), dtype=bool)
    if split not in (None, "val") and table.rows_of_split("val").any():
        val_database, val = table.database_and_queries("val")
        val_ranked = rank_methods(val_database, val, methods, describers=describers)
        return ValidationQueries(val_ranked, val, val_database, everything, "the val split")
    if len(queries) < 2:
        raise SemlocInputError(f"{table.source}: a hybrid needs at least 2 queries to choose W")
    order = np.random.default_rng(seed).permutation(len(queries))
    held = np.zeros(len(queries), dtype=bool)
    held[order[: len(queries) // 2]] = True
    val = queries.subset(held)
    val = val.with_split("val")  # the half is this evaluation's validation split
    val_ranked = {m: _rows(ranked[m], held) for m in methods}
    return ValidationQueries(val_ranked, val, database, ~held, f"a seeded half (seed {seed})")


def add_hybrids(
    ranked: dict[str, SearchResult],
    validation: ValidationQueries,
    requests: Sequence[HybridRequest],
    radius_m: float,
) -> dict[str, dict[str, Any]]:
    """Add each requested hybrid's lists to ``ranked`` (every evaluated query) and return
    its record: inputs, rule, ``w_selected`` (the W chosen, or given), where W was chosen,
    validation Recall@1s, and the ``fallback`` input taken instead of fusing (or None)."""
    records = {}
    for request in requests:
        for method in (request.ld, request.sd):
            if method not in ranked:
                raise SemlocInputError(f"--hybrid: {method!r} is not one of the methods")
        val = validation.ranked
        choice = choose_hybrid(
            val[request.ld],
            val[request.sd],
            validation.queries,
            validation.database,
            request.rule,
            k=min(FUSED_K, len(validation.database)),
            w=request.w,
            fallback=True,
            radius_m=radius_m,
        )
        k = min(FUSED_K, ranked[request.ld].indices.shape[1])
        ranked[request.name] = choice.apply(ranked[request.ld], ranked[request.sd], k)
        chosen = choice.to_dict()
        records[request.name] = {
            "inputs": [request.ld, request.sd],
            "w_selected": chosen.pop("w"),
            **chosen,
            "w_given": request.w is not None,
            "validation_queries": f"{len(validation.queries)} from {validation.source}",
        }
    return records


def keep_scored(
    ranked: Mapping[str, SearchResult], queries: GeoImageTable, scored: np.ndarray
) -> tuple[dict[str, SearchResult], GeoImageTable]:
    """Every method's lists and the query table restricted to the scored queries."""
    if scored.all():
        return dict(ranked), queries
    return {m: _rows(r, scored) for m, r in ranked.items()}, queries.subset(scored)


def hybrids_markdown(records: Mapping[str, Mapping[str, Any]]) -> str:
    """The hybrids' choices: rule, W, validation Recall@1 of the hybrid and its inputs, and
    the input used instead where the hybrid did not beat it."""
    lines = [
        "## Hybrids",
        "",
        "W chosen on validation queries that are not scored; a hybrid that does not beat "
        "its better input there is replaced by that input.",
        "",
        "| hybrid | rule | W | validation queries | val R@1 hybrid | val R@1 LD | val R@1 SD "
        "| used |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, r in records.items():
        v = r["validation"]
        used = "fused" if r["fallback"] is None else f"{r['fallback'].upper()} input alone"
        w = f"{r['w_selected']:g}" + (" (given)" if r["w_given"] else "")
        lines.append(
            f"| {name} | {r['rule']} | {w} | {r['validation_queries']} | {v['recall@1']:.3f} "
            f"| {v['ld_recall@1']:.3f} | {v['sd_recall@1']:.3f} | {used} |"
        )
    return "\n".join(lines) + "\n"
