"""The scalars a Lightning ``TensorBoardLogger`` wrote, read back for cards and benchmarks."""

from __future__ import annotations

from pathlib import Path


def logged_scalars(run: Path) -> dict[str, list[tuple[int, float]]]:
    """``{tag: [(step, value), ...]}`` of every scalar in the event files of ``run`` (all of
    them: no sampling), empty when the folder holds none."""
    if not any(Path(run).glob("events.out.tfevents.*")):
        return {}
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run), size_guidance={"scalars": 0})
    events.Reload()
    return {
        tag: [(e.step, float(e.value)) for e in events.Scalars(tag)]
        for tag in events.Tags()["scalars"]
    }
