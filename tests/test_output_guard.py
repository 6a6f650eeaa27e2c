"""Commands write only into folders they made or outputs semloc wrote: a user's folder in
the way is refused in one line and left as it was; concurrent writers leave one output."""

from __future__ import annotations

import signal
import threading
from pathlib import Path

import pytest
from conftest import one_line_error, unit_store

from semloc.cli import main
from semloc.errors import SemlocInputError
from semloc.io import guard_output
from semloc.retrieval.index import SIDECAR_FILE, build_index

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent
PIPELINE = REPO / "configs" / "pipeline" / "synthtown.yaml"
LOCALIZER = "localizer-synthtown-small"
EXIT_CODES = {signal.SIGTERM: 143, signal.SIGINT: 130}


# -------------------------------------------------------------- output guard
def test_guard_output_allows_only_semloc_outputs(tmp_path):
    assert guard_output(tmp_path / "new", "index.json", "an index folder") == tmp_path / "new"
    (tmp_path / "empty").mkdir()
    guard_output(tmp_path / "empty", "index.json", "an index folder")
    (tmp_path / "ours").mkdir()
    (tmp_path / "ours" / "index.json").write_text("{}")
    guard_output(tmp_path / "ours", "index.json", "an index folder")
    (tmp_path / "a-file").write_text("keep me")
    (tmp_path / "dataset").mkdir()
    (tmp_path / "dataset" / "manifest.csv").write_text("path\n")
    for foreign in ("a-file", "dataset"):
        with pytest.raises(SemlocInputError, match=f"{foreign}: exists and is not an index"):
            guard_output(tmp_path / foreign, "index.json", "an index folder")


def test_index_build_replaces_only_an_index_folder(tmp_path, capsys):
    store = unit_store(tmp_path / "db")
    build = ["index", "build", "--store", str(store.path)]
    a_file, dataset = tmp_path / "notes.txt", tmp_path / "dataset"
    a_file.write_text("keep me")
    dataset.mkdir()
    (dataset / "manifest.csv").write_text("path,traversal\n")
    for target in (a_file, dataset):
        one_line_error(capsys, [*build, "--out", str(target)], str(target), "not an index folder")
    assert a_file.read_text() == "keep me" and (dataset / "manifest.csv").is_file()
    index = tmp_path / "index"
    assert main([*build, "--out", str(index)]) == 0
    assert main([*build, "--out", str(index)]) == 0  # its own output: replaced
    assert (index / SIDECAR_FILE).is_file()


def test_file_outputs_refuse_folders_and_unknown_suffixes(tmp_path, capsys):
    store = unit_store(tmp_path / "db")
    build_index(store).save(tmp_path / "index")
    search = ["index", "search", "--index", str(tmp_path / "index"), "--queries", str(store.path)]
    one_line_error(capsys, [*search, "--out", str(tmp_path)], str(tmp_path), "is a folder")
    one_line_error(capsys, [*search, "--out", str(tmp_path / "hits.txt")], "hits.txt", ".json")
    localize = ["localize", "--bundle", LOCALIZER, str(tmp_path / "query.png")]
    one_line_error(capsys, [*localize, "--viz", str(tmp_path)], str(tmp_path), "is a folder")
    one_line_error(capsys, [*localize, "--viz", str(tmp_path / "out.xyz")], "out.xyz", ".png")


def test_concurrent_index_saves_all_succeed_and_leave_one_folder(tmp_path):
    index = build_index(unit_store(tmp_path / "db"))
    errors: list[Exception] = []

    def save_repeatedly(target: Path, start: threading.Barrier) -> None:
        start.wait()
        try:
            for _ in range(10):
                index.save(target)
        except Exception as exc:  # noqa: BLE001 - any failure is the finding
            errors.append(exc)

    for attempt in range(10):  # the race needs a few tries to show
        target, start = tmp_path / f"maps-{attempt}" / "idx", threading.Barrier(3)
        threads = [threading.Thread(target=save_repeatedly, args=(target, start)) for _ in range(3)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        assert errors == []
        assert [p.name for p in target.parent.iterdir()] == ["idx"]  # no .idx.old.* / .tmp
        assert len(type(index).load(target)) == len(index)


# ------------------------------------------------- output folders semloc did not create
def _listing(folder: Path) -> dict[str, str]:
    return {p.name: p.read_text() for p in sorted(folder.iterdir())}


def test_evaluate_refuses_a_users_folder_and_reruns_into_its_own(synthtown_tiny, tmp_path, capsys):
    mine = tmp_path / "notes"
    mine.mkdir()
    (mine / "report.md").write_text("my own report\n")
    argv = ["evaluate", "--data", str(synthtown_tiny), "--methods", "thumbnail"]
    one_line_error(capsys, [*argv, "--out", str(mine)], str(mine), "not an evaluation report")
    assert _listing(mine) == {"report.md": "my own report\n"}
    out = tmp_path / "report"
    assert main([*argv, "--out", str(out)]) == 0
    (out / "report.md").unlink()
    assert main([*argv, "--out", str(out)]) == 0  # its own earlier output: written again
    assert "thumbnail" in (out / "report.md").read_text()


@pytest.mark.parametrize("command", ["extract", "extract --merge", "pipeline"])
def test_folder_outputs_refuse_a_users_folder(
    command, pr_checkpoint, synthtown_tiny, tmp_path, capsys
):
    mine = tmp_path / "notes"
    mine.mkdir()
    (mine / "report.md").write_text("my own report\n")
    argv = {
        "extract": ["extract", "--ckpt", str(pr_checkpoint), "--data", str(synthtown_tiny)],
        "extract --merge": ["extract", "--merge", str(tmp_path / "shards")],
        "pipeline": ["pipeline", "--config", str(PIPELINE), "--quick"],
    }[command]
    one_line_error(capsys, [*argv, "--out", str(mine)], str(mine), "choose a new or empty")
    assert _listing(mine) == {"report.md": "my own report\n"}
