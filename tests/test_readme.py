"""Every ```python block of README.md runs as written (the reader's first contact with the API)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # simulator runs, training or Ray

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_the_readme_has_its_snippets():
    assert len(BLOCKS) == 3
    # the line / circle snippet builds the env the shipped policies were trained in
    assert "policy.make_env()" in BLOCKS[1] and '("line", "circle")' in BLOCKS[1]


@pytest.mark.parametrize("k", range(len(BLOCKS)))
def test_readme_snippet_runs(k, capsys):
    exec(compile(BLOCKS[k], f"README.md block {k + 1}", "exec"), {"__name__": "readme"})
    out = capsys.readouterr().out
    if k < 2:
        assert "E_g/d* = " in out


def test_every_experiment_folder_is_named_in_the_experiments_index():
    """``experiments/README.md`` indexes the folder: each ``experiments/<name>/`` appears there
    as ``<name>/`` (alone or in a table row), so a reader of a fresh clone finds what it holds."""
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "experiments"
    text = (root / "README.md").read_text()
    folders = sorted(d.name for d in root.iterdir() if d.is_dir() and d.name != "__pycache__")
    missing = [n for n in folders if not re.search(rf"(?<![\w-]){re.escape(n)}/", text)]
    assert len(folders) > 20 and not missing, missing
