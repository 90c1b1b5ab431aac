"""The ``bulletform`` command dispatches to the programs; ``python -m bulletform`` is the same command."""

from __future__ import annotations

import subprocess
import sys

import pytest

from bulletform.cli import COMMANDS, main


def test_bulletform_command_lists_and_dispatches(capsys):
    assert main([]) == 0
    listing = capsys.readouterr().out
    assert all(name in listing for name in COMMANDS)
    assert main(["nonsense"]) == 2 and "unknown command 'nonsense'" in capsys.readouterr().err
    try:
        main(["compare", "--help"])
    except SystemExit as exc:  # argparse's --help
        assert exc.code == 0
    assert "DIR[@CONTROLLER]" in capsys.readouterr().out


@pytest.mark.slow
def test_python_dash_m_bulletform_runs_every_program(capsys):
    """One interpreter per form (``python -m bulletform``, and the old module paths, which are
    gone); every program's ``--help`` through the same dispatcher in process."""
    from bulletform.cli import main as dispatch

    out = subprocess.run(
        [sys.executable, "-m", "bulletform", "train", "--help"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert out.startswith("usage: python -m bulletform train")
    for name in COMMANDS:
        with pytest.raises(SystemExit) as exc:
            dispatch([name, "--help"])
        assert exc.value.code == 0
        assert capsys.readouterr().out.startswith(f"usage: python -m bulletform {name}"), name
    code = "; ".join(
        f"import importlib.util as u; assert u.find_spec('bulletform.{gone}') is None"
        for gone in ("train", "evaluate", "compare", "bench")
    )
    subprocess.run([sys.executable, "-c", code], check=True)
