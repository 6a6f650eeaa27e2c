"""Choosing a decision-level hybrid of two ranked methods on validation queries, and
applying the choice to others (thesis Section 4.6, Eq. 3.6).

The pipeline and ``semloc evaluate`` share this. A hybrid fuses an LD and an SD method's
top-k lists by a rule of :data:`~semloc.retrieval.list_fusion.adaptive.HYBRID_RULES`: ``eq3.6``
(:func:`~semloc.retrieval.list_fusion.rules.fuse`), ``linear``
(:func:`~semloc.retrieval.list_fusion.rules.fuse_linear`), each with one ``W`` given or swept on the
validation queries (:func:`~semloc.retrieval.list_fusion.rules.select_w`), or ``adaptive`` (a W per
query, :func:`~semloc.retrieval.list_fusion.adaptive.fit_adaptive`).

**Fallback.** Eq. 3.6 at W = 0 is not LD alone (the shared candidates are re-ranked by
both lists), and a W sweep has no "do not fuse" outcome, so on data where semantics do
not help, the validation-chosen hybrid can only lose. With ``fallback=True`` a hybrid
whose Recall@1 on the validation queries is not above its better input's is replaced by
that input (``fallback`` names it), so it never does worse than the better input there.
The pipeline keeps the thesis's hybrid as it is (``fallback=False``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError
from semloc.retrieval.list_fusion.adaptive import HYBRID_RULES, AdaptiveFusion, fit_adaptive
from semloc.retrieval.list_fusion.rules import FUSION_RULES, select_w
from semloc.retrieval.metrics import DEFAULT_RADIUS_M, is_positive_matrix, positives_from_table
from semloc.retrieval.search import SearchResult


def top(result: SearchResult, k: int) -> SearchResult:
    """The first ``k`` columns of a result (Eq. 3.6 fuses two top-k lists, thesis k = 10)."""
    return SearchResult(result.indices[:, :k], result.distances[:, :k])


@dataclass
class HybridChoice:
    """What was chosen for one hybrid on the validation queries.

    ``w``: the fixed W (for ``adaptive``, the W it falls back on per query);
    ``curve``: validation scores per W; ``fallback``: ``"ld"``/``"sd"`` when the fused
    lists are replaced by that input, else None; ``validation``: Recall@1 of the fused
    lists and of each input on the validation queries.
    """

    rule: str
    w: float
    curve: dict[float, dict[str, float]] = field(default_factory=dict)
    adaptive: AdaptiveFusion | None = None
    fallback: str | None = None
    validation: dict[str, float] = field(default_factory=dict)

    def apply(self, ld: SearchResult, sd: SearchResult, k: int) -> SearchResult:
        """The hybrid's top-``k`` lists from the inputs' lists of the same queries."""
        ld, sd = top(ld, k), top(sd, k)
        if self.fallback is not None:
            return {"ld": ld, "sd": sd}[self.fallback]
        if self.adaptive is not None:
            return self.adaptive.fuse(sd, ld)
        return FUSION_RULES[self.rule](sd, ld, self.w, k)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON values: rule, w, curve (string keys), fallback, validation, adaptive."""
        record: dict[str, Any] = {
            "rule": self.rule,
            "w": self.w,
            "curve": {str(w): scores for w, scores in self.curve.items()},
            "fallback": self.fallback,
            "validation": self.validation,
        }
        if self.adaptive is not None:
            record["adaptive"] = self.adaptive.to_dict()
        return record


def _recall_at_1(found: SearchResult, positives: list[np.ndarray]) -> float:
    return float(is_positive_matrix(found.indices[:, :1], positives)[:, 0].mean())


def choose_hybrid(
    ld_val: SearchResult,
    sd_val: SearchResult,
    queries_val: GeoImageTable,
    database_val: GeoImageTable,
    rule: str = "eq3.6",
    k: int = 10,
    w: float | None = None,
    fallback: bool = False,
    radius_m: float = DEFAULT_RADIUS_M,
) -> HybridChoice:
    """Choose the hybrid of ``rule`` on the validation lists (test rows are refused).

    ``w`` fixes the weight of ``eq3.6``/``linear`` instead of sweeping it; ``fallback``
    replaces a hybrid that does not beat its better input on these queries by that input
    (see the module docstring). ``k``: how many candidates of each list are fused.
    """
    if rule not in HYBRID_RULES:
        raise SemlocInputError(f"rule must be one of {'|'.join(HYBRID_RULES)}, got {rule!r}")
    ld_val, sd_val = top(ld_val, k), top(sd_val, k)
    args = (sd_val, ld_val, queries_val, database_val)
    if rule == "adaptive":
        if w is not None:
            raise SemlocInputError("a fixed W does not apply to the adaptive rule")
        model, curve = fit_adaptive(*args, radius_m=radius_m)
        choice = HybridChoice(rule, model.fixed_w, curve, adaptive=model)
    elif w is not None:
        if not 0.0 <= w <= 1.0:
            raise SemlocInputError(f"W must be in [0, 1], got {w}")
        curve = select_w(*args, grid=[w], radius_m=radius_m, rule=rule)[1]
        choice = HybridChoice(rule, float(w), curve)
    else:
        best, curve = select_w(*args, radius_m=radius_m, rule=rule)
        choice = HybridChoice(rule, best, curve)
    positives = positives_from_table(queries_val, database_val, radius_m)
    choice.validation = {
        "recall@1": _recall_at_1(choice.apply(ld_val, sd_val, k), positives),
        "ld_recall@1": _recall_at_1(ld_val, positives),
        "sd_recall@1": _recall_at_1(sd_val, positives),
    }
    better = "ld" if choice.validation["ld_recall@1"] >= choice.validation["sd_recall@1"] else "sd"
    if fallback and choice.validation["recall@1"] <= choice.validation[f"{better}_recall@1"]:
        choice.fallback = better
    return choice
