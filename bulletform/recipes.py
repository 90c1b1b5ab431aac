"""TOML recipes that build on each other: ``extends = "other.toml"`` (train and evaluate configs).

A file's keys replace its parent's key by key (a table such as ``[impairments]`` or a list such
as ``[[stages]]`` is replaced whole, not merged); the path is relative to the file that names
it. ``[[more_stages]]`` tables are appended to the parent's ``stages`` instead, so a lever that
adds a stage to a recipe need not restate the recipe's. The chain is resolved before any
validation, so the config classes see one flat table.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

EXTENDS = "extends"
MORE_STAGES = "more_stages"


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
    if parent is None:
        return values
    if not isinstance(parent, str):
        raise ValueError(f"{path}: {EXTENDS} must be a file name, got {parent!r}")
    base = read_recipe(path.parent / parent, tuple(chain))
    out = {**base, **values}
    if more is not None:
        out["stages"] = [*base.get("stages", []), *more]
    return out
