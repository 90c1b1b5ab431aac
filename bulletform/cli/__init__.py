"""The command-line programs, one module each, and the ``bulletform`` command that runs them.

``bulletform train|evaluate|compare|bench|ship [ARGS]`` is ``python -m bulletform.cli.<name>
[ARGS]`` (``python -m bulletform train`` and the other old module paths still work). Each
program's ``--help`` explains it.
"""

from __future__ import annotations

import importlib
import sys

COMMANDS = {
    "train": ("bulletform.cli.train", "DAgger training from a TOML config (paper Algorithm 1)"),
    "evaluate": ("bulletform.cli.evaluate", "evaluation protocols and one-off runs, reports"),
    "compare": ("bulletform.cli.compare", "evaluation folders side by side on shared starts"),
    "bench": ("bulletform.cli.bench", "performance figures into bench/results.json"),
    "ship": ("bulletform.cli.ship", "copy a trained run's policy into the package"),
    "replay": ("bulletform.cli.replay", "a policy on a rosbag2 bag's recorded scans"),
}


def usage() -> str:
    rows = "\n".join(f"  {name:9s} {what}" for name, (_, what) in COMMANDS.items())
    return f"usage: bulletform COMMAND [ARGS]   (bulletform COMMAND --help for each)\n\n{rows}"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage())
        return 0
    if argv[0] not in COMMANDS:
        print(f"bulletform: unknown command {argv[0]!r}\n\n{usage()}", file=sys.stderr)
        return 2
    module = importlib.import_module(COMMANDS[argv[0]][0])
    return int(module.main(argv[1:]) or 0)
