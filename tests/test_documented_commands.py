"""Every command line that README.md and docs/*.md show still parses: ``python -m bulletform
COMMAND ...`` against that program's own argument parser (a flag renamed or removed fails here),
every ``.toml``/``.py`` file a command names exists, ``make TARGET`` is a Makefile target, and the
README's compare example compares (its two sources share starts)."""

from __future__ import annotations

import importlib
import re
import shlex
from pathlib import Path

import pytest

from bulletform.cli import COMMANDS

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
STARTS = ("python -m bulletform ", "bulletform ", "make ", "python experiments/", "python tests/")
PLACEHOLDERS = ("...", "…", "<", "DIR", "runs/x", "/tmp/", "BAG", "KEY", "N=")


def command_lines() -> list[tuple[str, str]]:
    """(document, line) for each command shown in a code block or an inline code span."""
    out = []
    for doc in DOCS:
        text = doc.read_text()
        blocks = re.findall(r"```[a-z]*\n(.*?)```", text, flags=re.S)
        indented = re.findall(r"(?m)^    (\S.*)$", text)
        spans = re.findall(r"`([^`\n]+)`", text)
        for line in [ln for b in blocks for ln in b.splitlines()] + indented + spans:
            line = line.strip()
            if line.startswith(STARTS) and " / " not in line and "COMMAND" not in line:
                out.append((doc.name, line))
    return sorted(set(out))


def words(line: str) -> list[str]:
    line = re.sub(r"\s+#.*$", "", line).rstrip(" \\")  # a trailing comment, a continuation
    line = re.sub(r"\[([^\[\]]*)\]", r"\1", line)  # [--resume]: an optional part, shown
    try:
        return shlex.split(line)
    except ValueError:  # an inline span cut mid-quote
        return line.split()


COMMANDS_SHOWN = command_lines()


def test_the_docs_show_commands():
    programs = {words(line)[3] for _, line in COMMANDS_SHOWN if line.startswith("python -m")}
    assert {"train", "evaluate", "compare", "bench"} <= programs


@pytest.mark.parametrize("doc,line", COMMANDS_SHOWN)
def test_documented_command_parses(doc, line):
    argv = words(line)
    named = [w for w in argv if w.endswith((".toml", ".py")) and not w.startswith("-")]
    for w in named:
        path = w.split("=", 1)[-1]
        if not any(p in path for p in PLACEHOLDERS):
            assert (ROOT / path).is_file(), f"{doc}: `{line}` names {path}, which does not exist"
    if argv[:2] == ["python", "-m"] or argv[0] == "bulletform":
        rest = argv[3:] if argv[0] == "python" else argv[1:]
        if not rest or rest[0] not in COMMANDS:
            pytest.fail(f"{doc}: `{line}`: no program {rest[:1]}")
        if any(p in line for p in PLACEHOLDERS[:3]) or len(rest) == 1:
            pytest.skip("an abridged command, or a program named in prose")
        parser = importlib.import_module(COMMANDS[rest[0]][0]).build_parser()
        try:
            parser.parse_args(rest[1:])
        except SystemExit as exc:  # --help exits 0
            if exc.code:
                pytest.fail(f"{doc}: `{line}` does not parse (exit {exc.code})")
    elif argv[0] == "make":
        targets = re.findall(r"(?m)^([a-z][a-z-]*):", (ROOT / "Makefile").read_text())
        for t in argv[1:]:
            if "=" not in t:
                assert t in targets, f"{doc}: `{line}`: no make target {t!r}"


def test_the_readme_compare_example_shares_starts():
    """The README evaluates reports/extended's N = 9 starts into /tmp/a, then compares them
    with the report: the evaluate line's seed and size must be starts the report holds."""
    from bulletform.evaluation.compare import Source, load_rows

    text = (ROOT / "README.md").read_text()
    evaluate = next(ln for _, ln in COMMANDS_SHOWN if "--out /tmp/a" in ln)
    compare = next(ln for _, ln in COMMANDS_SHOWN if ln.startswith("python -m bulletform compare"))
    assert evaluate in text and compare in text
    args = words(evaluate)
    seed = int(args[args.index("--seed") + 1])
    n = int(args[args.index("--num-robots") + 1])
    trials = int(args[args.index("--trials") + 1])
    report = Source.parse(words(compare)[4])
    rows = load_rows(report)
    have = {k[2] for k in rows if k[1] == n}
    assert set(range(seed, seed + trials)) <= have, f"{report.label} lacks seeds of `{evaluate}`"
