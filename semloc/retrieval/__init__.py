"""Retrieval: nearest-neighbour search, faiss indexes, keypoint voting, metrics and fusion.

The matching half of the method (thesis Sections 3.3 and 3.5.1, Section 4.1): turning
descriptors into ranked database lists (:mod:`~semloc.retrieval.search`,
:mod:`~semloc.retrieval.index`, :mod:`~semloc.retrieval.keypoints`), scoring them
(:mod:`~semloc.retrieval.metrics`, :mod:`~semloc.retrieval.scoring`), fusing two lists
(:mod:`~semloc.retrieval.list_fusion.rules`, Eq. 3.6) and naming the methods
(:mod:`~semloc.retrieval.method_registry`). Submodules are imported where used, so that importing
one of them does not pull in the others' dependencies.
"""
