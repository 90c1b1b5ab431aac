"""The ``bulletform`` command dispatches to the programs; the old module paths still run them."""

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
def test_old_module_paths_still_run():
    for module in ("bulletform.train", "bulletform.evaluate", "bulletform.compare"):
        out = subprocess.run(
            [sys.executable, "-m", module, "--help"], capture_output=True, text=True, check=True
        ).stdout
        assert out.startswith("usage: python -m " + module), module
