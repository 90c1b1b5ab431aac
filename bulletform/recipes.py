"""TOML recipes that build on each other: ``extends = "other.toml"`` (train and evaluate configs).

A file's keys replace its parent's key by key (a table such as ``[impairments]`` or a list such
as ``[[stages]]`` is replaced whole, not merged); the path is relative to the file that names
it. ``[[more_stages]]`` tables are appended to the parent's ``stages`` instead, so a lever that
adds a stage to a recipe need not restate the recipe's; an ``[[amend_stages]]`` table changes
the parent's stage with its ``start``, key by key, so a lever that changes one key of one stage
names only that. The chain is resolved before any validation, so the config classes see one
flat table.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

EXTENDS = "extends"
MORE_STAGES = "more_stages"
AMEND_STAGES = "amend_stages"


def _chain_text(chain: list[Path]) -> str:
    return " -> ".join(str(p) for p in chain)


def read_recipe(path: str | Path, _chain: tuple[Path, ...] = ()) -> dict:
    """The TOML table of ``path`` with its ``extends`` chain resolved (parents first, the
    file's own keys last). ``ValueError`` naming the chain for a missing parent or a cycle."""
    path = Path(path)
    here = path.resolve()
    chain = [*_chain, here]
    if here in _chain:
        raise ValueError(f"{EXTENDS}: cycle {_chain_text(chain)}")
    if not path.is_file():
        if _chain:
            raise ValueError(f"{EXTENDS}: no file {path} (chain {_chain_text(chain)})")
        raise FileNotFoundError(f"no config file {path}")
    with open(path, "rb") as fh:
        try:
            values = tomllib.load(fh)
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"{path}: not valid TOML ({exc})") from None
    parent = values.pop(EXTENDS, None)
    more = values.pop(MORE_STAGES, None)
    if more is not None:
        if parent is None:
            raise ValueError(
                f"{path}: {MORE_STAGES} adds to a parent's stages; name one with {EXTENDS}"
            )
        if "stages" in values:
            raise ValueError(
                f"{path}: set stages (replacing the parent's) or {MORE_STAGES}, not both"
            )
        if not isinstance(more, list) or not more or not all(isinstance(s, dict) for s in more):
            raise ValueError(
                f"{path}: {MORE_STAGES}: expected [[{MORE_STAGES}]] tables, got {more!r}"
            )
    amend = values.pop(AMEND_STAGES, None)
    if amend is not None:
        _check_amend(path, amend, parent, "stages" in values)
    if parent is None:
        return values
    if not isinstance(parent, str):
        raise ValueError(f"{path}: {EXTENDS} must be a file name, got {parent!r}")
    base = read_recipe(path.parent / parent, tuple(chain))
    out = {**base, **values}
    stages = list(base.get("stages", []))
    if amend is not None:
        stages = _amended(path, stages, amend)
    if more is not None:
        stages = [*stages, *more]
    if amend is not None or more is not None:
        out["stages"] = stages
    return out


def _check_amend(path: Path, amend, parent, has_stages: bool) -> None:
    """``ValueError`` for ``[[amend_stages]]`` without a parent, beside ``stages``, or not
    tables each with an integer ``start``, one table a start."""
    if parent is None:
        raise ValueError(
            f"{path}: {AMEND_STAGES} changes a parent's stages; name one with {EXTENDS}"
        )
    if has_stages:
        raise ValueError(f"{path}: set stages (replacing the parent's) or {AMEND_STAGES}, not both")
    if not isinstance(amend, list) or not amend or not all(isinstance(s, dict) for s in amend):
        raise ValueError(
            f"{path}: {AMEND_STAGES}: expected [[{AMEND_STAGES}]] tables, got {amend!r}"
        )
    starts = [s.get("start") for s in amend]
    for k, start in enumerate(starts, 1):
        if not isinstance(start, int) or isinstance(start, bool):
            raise ValueError(
                f"{path}: {AMEND_STAGES} table {k}: needs start = <the first episode of the "
                f"parent's stage it changes>, got {start!r}"
            )
        if len(amend[k - 1]) == 1:
            raise ValueError(f"{path}: {AMEND_STAGES} table {k} (start = {start}) changes no key")
    twice = sorted({s for s in starts if starts.count(s) > 1})
    if twice:
        raise ValueError(f"{path}: {AMEND_STAGES}: start = {twice[0]} amended twice")


def _amended(path: Path, stages: list, amend: list) -> list:
    """The parent's ``stages`` with each ``amend`` table's keys set in the stage of its ``start``."""
    out = [dict(s) for s in stages]
    by_start = {s.get("start"): s for s in out}
    for k, change in enumerate(amend, 1):
        stage = by_start.get(change["start"])
        if stage is None:
            have = ", ".join(str(s.get("start")) for s in stages) or "none"
            raise ValueError(
                f"{path}: {AMEND_STAGES} table {k}: the parent has no stage with start = "
                f"{change['start']} (its stages start at: {have})"
            )
        stage.update(change)
    return out
