"""The ``semloc evaluate`` command: what the command line asked, checked and loaded
before the output folder is made, then the report (:mod:`semloc.evaluation.report`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from semloc.descriptors.baselines import BASELINES
from semloc.errors import SemlocInputError
from semloc.evaluation.describers import checkpoint_describers, zoo_describers
from semloc.evaluation.hybrids import hybrid_requests
from semloc.evaluation.report import evaluate_and_report
from semloc.evaluation.reranking import mask_source, rerank_options
from semloc.io import claim_output_dir
from semloc.retrieval.scoring import MAX_N


def run_evaluation(
    data: Path,
    methods: Sequence[str],
    out: Path,
    *,
    format: str | None = None,
    split: str | None = None,
    segmenter: str | None = None,
    hybrid_pairs: Sequence[Sequence[str]] = (),
    fuse: str | None = None,
    w: float | None = None,
    seed: int = 0,
    rerank: str | None = None,
    rerank_k: int | None = None,
    rerank_semantic: str | None = None,
) -> Path:
    """Evaluate ``methods`` (baselines, checkpoint files, zoo cards or bundles,
    ``SEGMENTER+SD``) on the dataset at ``data`` and write the report into ``out``;
    returns the report's path.

    ``hybrid_pairs`` are (LD, SD) pairs to fuse with rule ``fuse`` (Eq. 3.6 by default)
    and a fixed ``w`` or one chosen on validation queries; ``fuse`` without pairs fuses
    the two learnt methods, LD first. A hybrid's inputs are evaluated too. Every model
    is loaded (and so checked) before ``out`` is made; ``out`` must be new, empty or an
    earlier semloc output (:func:`~semloc.io.claim_output_dir`). ``rerank`` (a matcher:
    sift, orb, lightglue) adds each method's top ``rerank_k`` re-ranked by local matches
    beside it; ``rerank_semantic`` (filter, static, fitted) its semantic re-ranking too, with
    the masks of ``segmenter`` or, without one, the dataset's label maps."""
    reranking = rerank_options(rerank, rerank_k, MAX_N, rerank_semantic)
    masks = None
    if reranking is not None and reranking.semantic != "none":
        masks = mask_source(segmenter)
    methods = list(methods)
    learnt = [m for m in methods if m not in BASELINES]
    pairs = list(hybrid_pairs)
    if not pairs and fuse is not None:  # --fuse alone: the two learnt methods, LD first
        if len(learnt) != 2:
            raise SemlocInputError(
                f"--fuse without --hybrid fuses two learnt methods (LD then SD), got {learnt}"
            )
        pairs = [learnt]
    hybrids = hybrid_requests(pairs, fuse or "eq3.6", w)
    methods += [m for h in hybrids for m in (h.ld, h.sd) if m not in methods]
    learnt = [m for m in methods if m not in BASELINES]
    checkpoints = [m for m in learnt if Path(m).is_file()]
    zoo = [m for m in learnt if m not in checkpoints]
    describers = checkpoint_describers(checkpoints, segmenter)
    describers |= zoo_describers(zoo, segmenter) if zoo else {}
    return evaluate_and_report(
        data,
        methods,
        claim_output_dir(out, "an evaluation report folder"),
        split=split,
        format=format,
        describers=describers,
        hybrids=hybrids,
        seed=seed,
        reranking=reranking,
        masks=masks,
    )
