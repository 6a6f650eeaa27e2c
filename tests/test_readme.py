"""The README's Python example runs as written and finds the sample's place."""

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_the_readme_python_example_localizes_the_sample(monkeypatch, capsys):
    readme = (REPO / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", readme, flags=re.DOTALL)
    assert len(blocks) == 1 and "Localizer.load" in blocks[0]
    monkeypatch.chdir(REPO)
    exec(compile(blocks[0], "README.md", "exec"), {})
    lat, lon, path = capsys.readouterr().out.split()
    assert -90 <= float(lat) <= 90 and -180 <= float(lon) <= 180
    assert path.endswith(".png")
