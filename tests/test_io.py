"""Atomic writes: the content lands in one step and with the usual file permissions."""

from __future__ import annotations

import os
import stat

from semloc.io import atomic_dir, write_json_atomic, write_text_atomic


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_atomic_outputs_get_umask_modes_not_private_temp_modes(tmp_path):
    umask = os.umask(0)
    os.umask(umask)
    write_text_atomic(tmp_path / "a.txt", "x")
    write_json_atomic(tmp_path / "b.json", {"x": 1})
    with atomic_dir(tmp_path / "bundle") as tmp:
        (tmp / "f").write_text("y")
    assert _mode(tmp_path / "a.txt") == 0o666 & ~umask
    assert _mode(tmp_path / "b.json") == 0o666 & ~umask
    assert _mode(tmp_path / "bundle") == 0o777 & ~umask
    assert (tmp_path / "a.txt").read_text() == "x"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp left
