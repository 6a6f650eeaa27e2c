"""List fusion: one ranked list from two (SD-VL's and LD-VL's), the decision-level
Hybrid-VL of thesis Section 3.5.1.

- :mod:`.rules`: the fusion rules (Eq. 3.6 on equalised distances, the linear rule) and
  the sweep that picks ``W`` on validation queries;
- :mod:`.adaptive`: a ``W`` per query, from features of the two lists;
- :mod:`.choice`: the one place that picks a rule and its ``W`` on the validation split,
  with the fallback to LD-VL (used by the pipeline and by ``semloc evaluate``).
"""
