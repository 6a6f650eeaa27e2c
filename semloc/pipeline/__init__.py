"""The end-to-end pipeline (``semloc pipeline``).

:func:`run_pipeline` chains the stages of :mod:`semloc.pipeline.stages` with cached
artifacts (:mod:`semloc.pipeline.cache`); it holds no method logic of its own
(docs/architecture.md).
"""

from semloc.pipeline.runner import run_pipeline

__all__ = ["run_pipeline"]
