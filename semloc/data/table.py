"""GeoImageTable: the one data contract every reader produces (docs/architecture.md).

One row per image with columns ``path`` (relative to ``root`` or absolute),
``traversal``, ``role`` (``database`` | ``query``), ``lat``/``lon`` (WGS84 degrees,
may be NaN for datasets without GPS), ``frame``, ``split`` (``train`` | ``val`` |
``test``, empty when unassigned) and optional ``timestamp``, ``condition``,
``heading``, ``label_path``. Datasets without positions carry explicit ground
truth instead: ``positives`` maps a query path to the database paths that count
as correct. Nothing downstream knows the source format.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from semloc.errors import SemlocInputError
from semloc.geo import POSITION_RANGE, invalid_positions
from semloc.io import read_json_sidecar, write_text_atomic

REQUIRED_COLUMNS = ("path", "traversal", "role", "lat", "lon", "frame", "split")
OPTIONAL_COLUMNS = ("timestamp", "condition", "heading", "label_path")
ROLES = ("database", "query")
SPLITS = ("train", "val", "test", "")
POSITIVES_FILE = "positives.json"


def _rows(mask: np.ndarray, limit: int = 5) -> str:
    idx = np.flatnonzero(mask)
    shown = ", ".join(str(i) for i in idx[:limit])
    return shown + (f" ... ({len(idx)} rows)" if len(idx) > limit else "")


@dataclass
class GeoImageTable:
    """A validated table of geo-tagged images (see module docstring for the columns).

    ``source`` names where the table came from (a manifest file or a dataset
    folder) so that every error message can point at it.
    """

    df: pd.DataFrame
    root: Path | None = None
    positives: dict[str, list[str]] | None = None
    source: str = "<table>"
    _checked: bool = field(default=False, repr=False)

    def __post_init__(self) -> None:
        self.df = self._normalise(self.df)
        if self.root is not None:
            self.root = Path(self.root)
        self.validate()

    # ------------------------------------------------------------------ building
    @classmethod
    def from_records(
        cls,
        records: Iterable[Mapping],
        root: str | Path | None = None,
        positives: dict[str, list[str]] | None = None,
        source: str = "<table>",
    ) -> GeoImageTable:
        """Build from an iterable of row dicts (missing optional columns are filled)."""
        root = None if root is None else Path(root)
        return cls(pd.DataFrame(list(records)), root=root, positives=positives, source=source)

    def _normalise(self, df: pd.DataFrame) -> pd.DataFrame:
        df = df.copy()
        missing = [c for c in ("path", "traversal", "role") if c not in df.columns]
        if missing:
            raise SemlocInputError(f"{self.source}: missing column(s) {', '.join(missing)}")
        for col in ("lat", "lon", "heading"):
            df[col] = pd.to_numeric(df[col], errors="coerce") if col in df else np.nan
        if "frame" not in df:
            df["frame"] = df.groupby("traversal", sort=False).cumcount()
        df["frame"] = pd.to_numeric(df["frame"], errors="coerce")
        bad_frame = df["frame"].isna().to_numpy()
        if bad_frame.any():
            raise SemlocInputError(
                f"{self.source}: field 'frame' is not an integer in rows {_rows(bad_frame)}"
            )
        df["frame"] = df["frame"].astype(np.int64)
        for col in ("path", "traversal", "role", "split", "condition", "label_path", "timestamp"):
            if col not in df:
                df[col] = ""
            # as objects first: an all-empty column reads as float NaN, and pandas will
            # refuse to fill a float column with a string
            df[col] = df[col].astype(object).fillna("").astype(str)
        df.loc[df["condition"] == "", "condition"] = df["traversal"]
        ordered = list(REQUIRED_COLUMNS) + list(OPTIONAL_COLUMNS)
        extra = [c for c in df.columns if c not in ordered]
        return df[ordered + extra].reset_index(drop=True)

    # ---------------------------------------------------------------- validation
    def validate(self, check_files: bool = False) -> GeoImageTable:
        """Check the contract; raise :class:`SemlocInputError` naming the offending rows.

        Checks: non-empty, known roles and splits, unique paths, coordinates either
        all present and in range or all absent per traversal (no NaN holes), explicit
        positives referring to existing rows, and (``check_files``) that every image
        and label file exists.
        """
        df, src = self.df, self.source
        if len(df) == 0:
            raise SemlocInputError(f"{src}: no images (empty table)")
        bad = ~df["role"].isin(ROLES)
        if bad.any():
            raise SemlocInputError(
                f"{src}: field 'role' must be one of {'|'.join(ROLES)}; got "
                f"{sorted(set(df.loc[bad, 'role']))} in rows {_rows(bad.to_numpy())}"
            )
        bad = ~df["split"].isin(SPLITS)
        if bad.any():
            raise SemlocInputError(
                f"{src}: field 'split' must be train|val|test or empty; got "
                f"{sorted(set(df.loc[bad, 'split']))} in rows {_rows(bad.to_numpy())}"
            )
        bad = (df["path"] == "").to_numpy()
        if bad.any():
            raise SemlocInputError(f"{src}: empty 'path' in rows {_rows(bad)}")
        dup = df["path"].duplicated(keep=False).to_numpy()
        if dup.any():
            first = df.loc[dup, "path"].iloc[0]
            raise SemlocInputError(f"{src}: duplicate path {first!r} in rows {_rows(dup)}")
        self._validate_coordinates()
        if self.positives is not None:
            self._validate_positives()
        if check_files:
            self.check_files()
        return self

    def _validate_coordinates(self) -> None:
        df, src = self.df, self.source
        lat, lon = df["lat"].to_numpy(), df["lon"].to_numpy()
        has = ~np.isnan(lat) & ~np.isnan(lon)
        if not has.any():
            if self.positives is None:
                raise SemlocInputError(
                    f"{src}: no coordinates (lat/lon) and no explicit positives: no ground truth"
                )
            return
        half = np.isnan(lat) ^ np.isnan(lon)
        if half.any():
            raise SemlocInputError(f"{src}: lat or lon missing (NaN) in rows {_rows(half)}")
        if self.positives is None and (~has).any():
            raise SemlocInputError(f"{src}: lat/lon are NaN in rows {_rows(~has)}")
        bad = has & invalid_positions(lat, lon)
        if bad.any():
            raise SemlocInputError(
                f"{src}: coordinates out of range or infinite (expected {POSITION_RANGE}) "
                f"in rows {_rows(bad)}"
            )

    def _validate_positives(self) -> None:
        """Keys must be query rows; values database rows, unless this table holds only queries
        (a query subset keeps its ground truth, which points at a database held elsewhere)."""
        assert self.positives is not None  # validate() calls this only with positives
        paths = dict(zip(self.df["path"], self.df["role"], strict=True))
        has_database = "database" in paths.values()
        for q, dbs in self.positives.items():
            if not isinstance(dbs, list) or not all(isinstance(d, str) for d in dbs):
                raise SemlocInputError(
                    f"{self.source}: positives of {q!r}: expected a list of database paths, "
                    f"got {dbs!r}"
                )
            if paths.get(q) != "query":
                raise SemlocInputError(f"{self.source}: positives refer to unknown query {q!r}")
            for d in dbs:
                if has_database and paths.get(d) != "database":
                    raise SemlocInputError(
                        f"{self.source}: positives of {q!r} refer to unknown database image {d!r}"
                    )

    def check_files(self) -> None:
        """Raise naming the first rows whose image (or label) file does not exist."""
        for col in ("path", "label_path"):
            values = self.df[col]
            present = values != ""
            missing = np.array([bool(p) and not self.resolve(p).is_file() for p in values])
            if (missing & present.to_numpy()).any():
                first = self.resolve(values[missing].iloc[0])
                raise SemlocInputError(
                    f"{self.source}: {col} file not found: {first} (rows {_rows(missing)})"
                )

    # ------------------------------------------------------------------- queries
    def resolve(self, path: str) -> Path:
        """Absolute path of a row's ``path`` (relative paths are under ``root``)."""
        p = Path(path)
        return p if p.is_absolute() or self.root is None else self.root / p

    def __len__(self) -> int:
        return len(self.df)

    @property
    def has_positions(self) -> bool:
        """True when every row has lat/lon (ground truth by distance)."""
        return bool(self.df[["lat", "lon"]].notna().all().all())

    def latlon(self) -> np.ndarray:
        """(n, 2) float64 array of lat/lon degrees in row order."""
        return self.df[["lat", "lon"]].to_numpy(dtype=np.float64)

    def subset(self, mask_or_rows, source: str | None = None) -> GeoImageTable:
        """A new table of the selected rows.

        Explicit positives are kept for the selected queries; their database lists are
        restricted to the selected database rows unless no database row is selected.
        """
        sub = self.df.loc[mask_or_rows].reset_index(drop=True)
        pos = None
        if self.positives is not None:
            keep = set(sub["path"])
            keep_db = keep if (sub["role"] == "database").any() else None
            pos = {
                q: [d for d in ds if keep_db is None or d in keep_db]
                for q, ds in self.positives.items()
                if q in keep
            }
        return GeoImageTable(sub, root=self.root, positives=pos, source=source or self.source)

    def select(
        self,
        role: str | None = None,
        traversal: str | Iterable[str] | None = None,
        split: str | Iterable[str] | None = None,
    ) -> GeoImageTable:
        """Rows matching all given filters; raises if nothing matches."""
        mask = np.ones(len(self.df), dtype=bool)
        for col, want in (("role", role), ("traversal", traversal), ("split", split)):
            if want is None:
                continue
            values = [want] if isinstance(want, str) else list(want)
            mask &= self.df[col].isin(values).to_numpy()
        if not mask.any():
            raise SemlocInputError(
                f"{self.source}: no images with role={role} traversal={traversal} split={split}"
            )
        return self.subset(mask)

    def database_and_queries(self, split: str | None = None) -> tuple[GeoImageTable, GeoImageTable]:
        """The ``database`` and ``query`` rows (of ``split`` when given), in table order;
        raises naming the split when either is empty."""
        rows = np.ones(len(self.df), dtype=bool) if split is None else self.rows_of_split(split)
        role = self.df["role"].to_numpy()
        database, queries = rows & (role == "database"), rows & (role == "query")
        if not database.any() or not queries.any():
            where = "" if split is None else f" of split {split!r}"
            raise SemlocInputError(f"{self.source}: no database or no query images{where}")
        return self.subset(database), self.subset(queries)

    def rows_of_split(self, split: str) -> np.ndarray:
        """Boolean mask of the rows of ``split``."""
        return self.df["split"].to_numpy() == split

    def is_database(self) -> np.ndarray:
        """Boolean mask of the ``database`` rows."""
        return self.df["role"].to_numpy() == "database"

    def restrict_queries(self, traversals: Iterable[str]) -> GeoImageTable:
        """Every database row and the query rows of ``traversals`` (each must exist)."""
        wanted = list(traversals)
        unknown = sorted(set(wanted) - set(self.traversals))
        if unknown:
            raise SemlocInputError(
                f"{self.source}: query_traversals {unknown} not in {self.traversals}"
            )
        keep = self.is_database() | self.df["traversal"].isin(wanted).to_numpy()
        return self.subset(keep)

    @property
    def needs_split(self) -> bool:
        """True when no row has a split yet. Rows with an empty split in a split table are
        guard-gap rows, so a split table is never re-cut unless asked (``resplit``)."""
        return not (self.df["split"] != "").any()

    def query_traversals(self) -> list[str]:
        """Traversals holding query rows, sorted."""
        return sorted(self.df.loc[self.df["role"] == "query", "traversal"].unique())

    def has_labels(self) -> bool:
        """True when every row has a ``label_path``."""
        return bool((self.df["label_path"] != "").all())

    def column(self, name: str) -> np.ndarray:
        """The values of column ``name`` as an array, in row order."""
        return self.df[name].to_numpy()

    def row(self, i: int) -> dict[str, Any]:
        """The values of row ``i`` (in row order) by column name."""
        return self.df.iloc[i].to_dict()

    def records(self) -> Iterator[Any]:
        """Every row as a named tuple (``row.path``, ``row.lat``, ...), in row order."""
        return self.df.itertuples(index=False)

    def paths(self, column: str = "path") -> list[str]:
        """The values of a path column as stored (relative or absolute), in row order."""
        return self.df[column].tolist()

    def absolute(self, column: str = "path") -> list[str]:
        """The values of a path column as absolute paths (empty values stay empty)."""
        return [str(self.resolve(p).resolve()) if p else "" for p in self.df[column]]

    def rebased(self, root: Path, paths: list[str], **columns: Any) -> GeoImageTable:
        """A copy under ``root`` with new image ``paths`` and column values; explicit
        positives (keyed by image path) are renamed along with the paths."""
        df = self.df.copy()
        rename = dict(zip(df["path"], paths, strict=True))
        df["path"] = paths
        for name, values in columns.items():
            df[name] = values
        positives = None
        if self.positives is not None:
            positives = {
                rename[q]: [rename.get(d, d) for d in dbs] for q, dbs in self.positives.items()
            }
        return GeoImageTable(df, root=root, positives=positives, source=self.source)

    def with_split(self, split: str) -> GeoImageTable:
        """A copy whose every row is in ``split``: e.g. a held-out half of the queries that
        an evaluation uses as its validation split."""
        return GeoImageTable(
            self.df.assign(split=split),
            root=self.root,
            positives=self.positives,
            source=self.source,
        )

    def with_absolute_paths(self, root: Path) -> GeoImageTable:
        """A copy under ``root`` whose ``path`` and ``label_path`` are absolute, so that the
        table can be saved anywhere and still find its images."""
        return self.rebased(root, self.absolute("path"), label_path=self.absolute("label_path"))

    @property
    def traversals(self) -> list[str]:
        """Traversal names in order of first appearance."""
        return list(dict.fromkeys(self.df["traversal"]))

    def counts(self) -> dict:
        """Nested counts ``{traversal: {role: n, "splits": {split: n}}}`` for `data info`."""
        out: dict = {}
        for trav, g in self.df.groupby("traversal", sort=False):
            entry: dict = {
                role: int((g["role"] == role).sum()) for role in ROLES if (g["role"] == role).any()
            }
            assigned = g[g["split"] != ""]
            if len(assigned):
                entry["splits"] = {
                    f"{s}/{r}": int(n)
                    for (s, r), n in assigned.groupby(["split", "role"]).size().items()
                }
            out[trav] = entry
        return out

    # ------------------------------------------------------------------ file I/O
    def save(self, manifest: str | Path) -> None:
        """Write ``manifest.csv`` (and ``positives.json`` beside it when present), atomically."""
        manifest = Path(manifest)
        write_text_atomic(manifest, self.df.to_csv(index=False, float_format="%.9f"))
        if self.positives is not None:
            write_text_atomic(
                manifest.parent / POSITIVES_FILE, json.dumps(self.positives, indent=1)
            )

    @classmethod
    def load(
        cls, manifest: str | Path, root: str | Path | None = None, check_files: bool = True
    ) -> GeoImageTable:
        """Read a manifest written by :meth:`save` (paths relative to its folder by default)."""
        manifest = Path(manifest)
        if manifest.is_dir():
            manifest = manifest / "manifest.csv"
        if not manifest.is_file():
            raise SemlocInputError(f"{manifest}: manifest not found")
        try:
            df = pd.read_csv(
                manifest, dtype={"path": str, "split": str, "label_path": str, "timestamp": str}
            )
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
            raise SemlocInputError(f"{manifest}: not a readable CSV manifest ({exc})") from None
        pos_file = manifest.parent / POSITIVES_FILE
        positives = (
            read_json_sidecar(pos_file, "explicit ground truth", ()) if pos_file.is_file() else None
        )
        table = cls(
            df,
            root=Path(root) if root else manifest.parent,
            positives=positives,
            source=str(manifest),
        )
        if check_files:
            table.check_files()
        return table
