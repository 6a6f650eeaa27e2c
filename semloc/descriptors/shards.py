"""Sharded extraction: ``N`` machines each describe a slice, merged into one store.

``semloc extract --shard i/N`` describes the ``i``-th of ``N`` contiguous slices of every
selected traversal (rows ``[i n / N, (i + 1) n / N)`` of its ``n`` rows) into the store
``<traversal>.shard-<i>-of-<N>``, whose sidecar says so (``shard``: index, count, rows,
rows of the whole traversal). ``semloc extract --merge DIR... --out DIR`` concatenates
the ``N`` shards of each traversal, checked to be complete, disjoint and of one model and
one image pipeline, into ``<traversal>.npy/.json``: the sidecar of a single run, and the
rows in the same order. Contiguous slices keep the merge a concatenation, and each
shard is resumable on its own as any store is.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from semloc.data.descriptor_store import DescriptorStore, DescriptorStoreWriter, store_files
from semloc.errors import SemlocInputError

SHARD_KEY = "shard"
_SHARD_NAME = re.compile(r"^(?P<traversal>.+)\.shard-(?P<index>\d+)-of-(?P<count>\d+)\.json$")
_MERGE_ROWS = 4096  # rows copied into the merged store at a time


@dataclass(frozen=True)
class Shard:
    """The ``index``-th (from 0) of ``count`` contiguous slices of a traversal's rows."""

    index: int
    count: int

    @classmethod
    def parse(cls, text: str) -> Shard:
        """``"i/N"`` with ``0 <= i < N``, else a one-line error."""
        match = re.fullmatch(r"(\d+)/(\d+)", text.strip())
        if match is None or not int(match[1]) < int(match[2]):
            raise SemlocInputError(f"--shard: expected i/N with 0 <= i < N, got {text!r}")
        return cls(int(match[1]), int(match[2]))

    def rows(self, n: int) -> range:
        """This shard's rows of a traversal of ``n`` rows."""
        return range(self.index * n // self.count, (self.index + 1) * n // self.count)

    def store_name(self, traversal: str) -> str:
        return f"{traversal}.shard-{self.index}-of-{self.count}"

    def record(self, n: int) -> dict[str, Any]:
        """The sidecar entry of this shard of a traversal of ``n`` rows."""
        rows = self.rows(n)
        return {"index": self.index, "count": self.count, "rows": [rows.start, rows.stop], "of": n}


def _shard_stores(folders: Sequence[Path]) -> dict[str, list[DescriptorStore]]:
    """Every shard store of ``folders``, by traversal, in shard order."""
    found: dict[str, list[DescriptorStore]] = {}
    for folder in folders:
        if not folder.is_dir():
            raise SemlocInputError(f"{folder}: shard folder not found")
        for sidecar in sorted(folder.glob("*.shard-*-of-*.json")):
            if _SHARD_NAME.match(sidecar.name):
                store = DescriptorStore.open(sidecar)
                found.setdefault(store.meta["traversal"], []).append(store)
    if not found:
        raise SemlocInputError(f"{', '.join(map(str, folders))}: no shard stores to merge")
    return {
        t: sorted(s, key=lambda store: store.meta[SHARD_KEY]["index"]) for t, s in found.items()
    }


def _whole_meta(traversal: str, shards: list[DescriptorStore]) -> dict[str, Any]:
    """The sidecar of the merged store, after checking that ``shards`` are the ``N``
    complete, contiguous slices of one traversal described alike."""
    records = [s.meta[SHARD_KEY] for s in shards]
    count, whole = records[0]["count"], records[0]["of"]
    if [r["index"] for r in records] != list(range(count)) or {r["count"] for r in records} != {
        count
    }:
        got = ", ".join(f"{r['index']}/{r['count']}" for r in records)
        raise SemlocInputError(f"{traversal}: shards {got} are not all {count} shards of it")
    bounds = [Shard(r["index"], count).rows(whole) for r in records]
    for store, record, rows in zip(shards, records, bounds, strict=True):
        if record["rows"] != [rows.start, rows.stop] or record["of"] != whole:
            raise SemlocInputError(f"{store.path}: rows {record['rows']} of another split")

    def described(store: DescriptorStore) -> dict[str, Any]:
        skip = {SHARD_KEY, "paths", "count", "created_with"}
        return {k: v for k, v in store.meta.items() if k not in skip}

    first = described(shards[0])
    for store in shards[1:]:
        if described(store) != first:
            raise SemlocInputError(
                f"{store.path}: described by another model or image pipeline than {shards[0].path}"
            )
    paths = [p for store in shards for p in store.paths]
    meta = {k: v for k, v in shards[0].meta.items() if k not in (SHARD_KEY, "dim", "count")}
    return meta | {"paths": paths}


def merge_shards(folders: Sequence[str | Path], out: str | Path) -> list[Path]:
    """Merge the shard stores found in ``folders`` into one store per traversal in ``out``
    (see the module docstring); returns the merged ``.npy`` paths, by traversal."""
    out = Path(out)
    merged = []
    for traversal, shards in _shard_stores([Path(f) for f in folders]).items():
        meta = _whole_meta(traversal, shards)
        dim = shards[0].dim
        with DescriptorStoreWriter(out / traversal, len(meta["paths"]), dim, meta) as writer:
            for store in shards:
                for start in range(0, len(store), _MERGE_ROWS):
                    writer.write(store.vectors[start : start + _MERGE_ROWS])
        merged.append(store_files(out / traversal)[0])
    return merged
