"""A wheel of semloc works without the checkout: it carries the cards, and a path card's
bundle comes from ``$SEMLOC_HOME/zoo/<name>/``.

The wheel is built (no build isolation: this venv's setuptools, no network) from a copy of
the files it is made of, so that no ``build/`` or egg-info is written into the checkout,
and installed with ``--no-deps`` into a fresh venv. That venv sees this one's installed
dependencies through a ``.pth`` line naming its site-packages; Python does not process the
``.pth`` files of a folder added that way, so the hook of semloc's editable install
(``__editable__.semloc-*.pth``) stays off and only the wheel's semloc can be imported. The
installed semloc runs from a folder outside the checkout.
"""

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest
import torch

from semloc.zoo import load
from semloc.zoo.cards import CARDS_DIR, REPO_ZOO, list_cards

REPO = Path(__file__).resolve().parents[1]
WHEEL_SOURCES = ("pyproject.toml", "README.md", "semloc")
TINY = "netvlad-ld-synthtown-tiny"
# In the installed venv: load the path card (fails: no bundle anywhere), place the bundle
# in $SEMLOC_HOME/zoo/<name>/ (argv[2] -> argv[3]), load it again and describe an image.
LOAD_SCRIPT = """
import json, shutil, sys
import semloc
from semloc.errors import SemlocInputError
from semloc.zoo import load
try:
    load(sys.argv[1])
    error = None
except SemlocInputError as exc:
    error = str(exc)
shutil.copytree(sys.argv[2], sys.argv[3])
descriptor = load(sys.argv[1]).describe(sys.argv[4])
print(json.dumps({"semloc": semloc.__file__, "error": error, "descriptor": descriptor.tolist()}))
"""


def _run(argv: list, cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    done = subprocess.run(
        [str(a) for a in argv], cwd=cwd, env=env, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    return done


def _build_wheel(tmp_path: Path) -> Path:
    source = tmp_path / "source"
    source.mkdir()
    for name in WHEEL_SOURCES:
        if (REPO / name).is_dir():
            ignore = shutil.ignore_patterns("__pycache__")
            shutil.copytree(REPO / name, source / name, ignore=ignore)
        else:
            shutil.copy(REPO / name, source / name)
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    offline = ["--no-deps", "--no-index", "--no-build-isolation"]
    _run([*pip, "wheel", *offline, "-w", tmp_path / "dist", source], cwd=tmp_path)
    (wheel,) = (tmp_path / "dist").glob("semloc-*.whl")
    return wheel


def _venv_with_wheel(tmp_path: Path, wheel: Path) -> Path:
    """A fresh venv with the wheel installed and this venv's dependencies visible."""
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", venv], cwd=tmp_path)
    python = venv / "bin" / "python"
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q", "--python", python]
    _run([*pip, "install", "--no-deps", "--no-index", wheel], cwd=tmp_path)
    # only now: pip must not see the editable semloc of this venv as already installed
    site = _run([python, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"], tmp_path)
    ours = dict.fromkeys(sysconfig.get_path(k) for k in ("purelib", "platlib"))
    (Path(site.stdout.strip()) / "semloc-test-dependencies.pth").write_text("\n".join(ours))
    return venv


@pytest.mark.slow
def test_an_installed_wheel_lists_the_cards_and_loads_a_bundle_from_semloc_home(tmp_path):
    wheel = _build_wheel(tmp_path)
    with zipfile.ZipFile(wheel) as archive:
        packaged = {n for n in archive.namelist() if n.startswith("semloc/zoo/model_cards/")}
        assert not [n for n in archive.namelist() if n.startswith("zoo/")]  # no bundles
    assert packaged == {f"semloc/zoo/model_cards/{p.name}" for p in CARDS_DIR.glob("*.yaml")}
    venv = _venv_with_wheel(tmp_path, wheel)
    outside, home = tmp_path / "elsewhere", tmp_path / "semloc-home"
    outside.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "SEMLOC_ZOO")}
    env["SEMLOC_HOME"] = str(home)

    listed = _run([venv / "bin" / "semloc", "zoo", "list", "--json"], outside, env).stdout
    assert {c["name"] for c in json.loads(listed)} == {c.name for c in list_cards()}

    placed = home / "zoo" / TINY
    image = next((REPO_ZOO / "samples").glob("*.png"))
    argv = [venv / "bin" / "python", "-c", LOAD_SCRIPT, TINY, REPO_ZOO / "bundles" / TINY]
    found = json.loads(_run([*argv, placed, image], outside, env).stdout)
    assert Path(found["semloc"]).is_relative_to(venv)
    assert found["error"] == (
        f"{TINY}: bundle not found; place it in {placed}/ ($SEMLOC_HOME/zoo/{TINY}/), e.g. a "
        f"copy of zoo/bundles/{TINY} of the semloc repository"
    )
    expected = load(TINY).describe(image)
    torch.testing.assert_close(torch.tensor(found["descriptor"]), expected, rtol=0, atol=1e-6)
