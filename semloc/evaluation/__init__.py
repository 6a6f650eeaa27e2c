"""``semloc evaluate``: score baselines, checkpoints and zoo models on a dataset, with
hybrids of any two of them, and write one report.

- :mod:`.command`: the command itself (:func:`run_evaluation`): the requested hybrids,
  every model loaded and checked, then the output folder, then the report;
- :mod:`.describers`: what describes each method's images (zoo card or bundle,
  ``SEGMENTER+SD``, checkpoint);
- :mod:`.hybrids`: hybrids with W chosen on validation queries that are never scored;
- :mod:`.report`: ranking, scoring, paired-bootstrap comparisons and the report files.
"""

from semloc.evaluation.command import run_evaluation

__all__ = ["run_evaluation"]
