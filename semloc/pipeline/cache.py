"""Stage records: when a stage may be skipped, when it resumes, when it starts over.

Every stage works in its own folder ``<out>/<stage>/``. Its *key* hashes the config
it reads and the records of the stages it reads from, so a change anywhere upstream
(a setting, a forced rerun) reaches every stage downstream. Three files say where a
stage stands:

- ``stage.json`` (written atomically when the stage finished): the key, the outputs,
  the wall time and a digest of all that (with the finishing time, so that a rerun
  upstream always changes the keys downstream). Same key → the stage is skipped.
- ``pending.json`` (written when the stage starts): the key of the run in progress.
  A stage with the same pending key resumes in its folder (its own resumable steps
  skip finished work: frames, masks, epochs, descriptor chunks); a stage whose
  folder belongs to another key is emptied first, so stale partial results are
  never mixed into a new run.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from semloc.errors import SemlocInputError
from semloc.io import write_json_atomic

RECORD = "stage.json"
PENDING = "pending.json"
LOCK = "pipeline.lock"
ENVIRONMENT_PACKAGES = (
    "semloc",
    "torch",
    "torchvision",
    "lightning",
    "numpy",
    "faiss-cpu",
    "albumentations",
    "segmentation-models-pytorch",
    "opencv-python-headless",
)


@contextmanager
def run_lock(out: Path) -> Iterator[None]:
    """Hold ``<out>/pipeline.lock`` for the run: a second pipeline in the same folder would
    write the same stage folders at the same time, so it is refused. The lock is the
    operating system's (``flock``), released even when the process is killed."""
    out.mkdir(parents=True, exist_ok=True)
    with (out / LOCK).open("a+") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip() or "?"
            raise SemlocInputError(
                f"{out}: another semloc pipeline (pid {holder}) is running in this folder"
            ) from None
        handle.seek(0)
        handle.truncate()
        handle.write(f"{os.getpid()}\n")
        handle.flush()
        yield


def stage_key(name: str, settings: Any, upstream: list[dict]) -> str:
    """Hash of a stage's name, settings and the upstream records it depends on."""
    payload = json.dumps(
        {"stage": name, "settings": settings, "upstream": [r["digest"] for r in upstream]},
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def _read(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def finished_record(folder: Path, key: str) -> dict | None:
    """The record of ``folder``'s stage if it finished with ``key``, else None."""
    record = _read(folder / RECORD)
    return record if record is not None and record.get("key") == key else None


def start(folder: Path, key: str, fresh: bool) -> bool:
    """Prepare ``folder`` for a run with ``key``; returns True when it resumes a partial run.

    ``fresh`` (``--force``) or a folder left by another key empties the folder first.
    """
    pending = _read(folder / PENDING)
    resumes = not fresh and pending is not None and pending.get("key") == key
    if not resumes and folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / RECORD).unlink(missing_ok=True)
    write_json_atomic(folder / PENDING, {"key": key})
    return resumes


def environment(seed: int | None) -> dict[str, Any]:
    """What a stage's numbers depend on besides its config: the training seed, the thread
    count (it changes float summation order) and the versions of the libraries that
    compute them."""
    import platform
    from importlib.metadata import PackageNotFoundError, version

    import torch

    versions: dict[str, str | None] = {"python": platform.python_version()}
    for package in ENVIRONMENT_PACKAGES:
        try:
            versions[package] = version(package)
        except PackageNotFoundError:
            versions[package] = None
    return {"seed": seed, "torch_threads": torch.get_num_threads(), "versions": versions}


def finish(
    folder: Path,
    key: str,
    outputs: dict,
    seconds: float,
    seed: int | None = None,
    resumed: bool = False,
) -> dict:
    """Write the stage's record (atomically) and drop its pending marker; returns the record.

    The record also holds the :func:`environment` the stage ran in (``seed`` is the
    training seed of a per-seed stage, None for a shared one) and, when the stage
    continued an interrupted run of the same key, ``"resumed": true``: a fit resumed from
    its ``last.ckpt`` sees another data order and RNG state than an uninterrupted one, so
    its numbers can differ (:func:`resumed_stages`, which the report names)."""
    finished = datetime.now(UTC).isoformat(timespec="seconds")
    body = {
        "key": key,
        "outputs": outputs,
        "seconds": round(seconds, 2),
        "finished": finished,
        "environment": environment(seed),
    }
    if resumed:
        body["resumed"] = True
    digest = hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()[:16]
    record = {**body, "digest": digest}
    write_json_atomic(folder / RECORD, record)
    (folder / PENDING).unlink(missing_ok=True)
    return record


def resumed_stages(root: Path) -> list[str]:
    """The stages in ``root`` (one run's folder) whose record says they were resumed."""
    records = sorted(root.glob(f"*/{RECORD}"))
    return [path.parent.name for path in records if (_read(path) or {}).get("resumed")]
