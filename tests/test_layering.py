"""The layering of docs/design.md: no module imports from a package above its floor."""

import ast
from pathlib import Path

import bulletform

ROOT = Path(bulletform.__file__).parent
TOP = "top"  # the pure top-level modules (bulletform/<name>.py)
ALLOWED = {  # floor -> the floors it may import (itself included), docs/design.md "Layout"
    TOP: {TOP},
    "sim": {"sim", TOP},
    "envs": {"envs", "sim", TOP},
    "ros": {"ros", TOP},
    "wrappers": {"wrappers", "ros", "envs", "sim", TOP},
    "marl": {"marl", "envs", "sim", TOP},
    "policy": {"policy", TOP},
    "evaluation": {"evaluation", "wrappers", "ros", "envs", "sim", "policy", TOP},
    "learning": {"learning", "evaluation", "wrappers", "ros", "envs", "sim", "policy", TOP},
}
EXCEPTIONS = {
    # Policy.make_env builds the policy's env by id, read from the package root at call time
    ("policy", "bulletform"),
    # the trainer records the package's __version__ in every policy file
    ("learning", "bulletform"),
}


def floor_of(module: str) -> str | None:
    """``bulletform.sim.lidar`` -> ``sim``; ``bulletform.graph`` -> top; the root and cli -> None."""
    parts = module.split(".")
    if parts[0] != "bulletform" or len(parts) == 1 or parts[1] == "__main__":
        return None
    if (ROOT / parts[1]).is_dir():
        return None if parts[1] in ("cli", "data") else parts[1]
    return TOP


def imports(path: Path, package: str) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against the file's package
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                out.add(".".join(base + ([node.module] if node.module else [])))
            elif node.module:
                out.add(node.module)
    return out


def test_floor_of_by_hand():
    assert floor_of("bulletform.sim.lidar") == "sim"
    assert floor_of("bulletform.graph") == TOP
    assert floor_of("bulletform.cli.train") is None and floor_of("bulletform") is None
    assert floor_of("bulletform.__main__") is None
    assert floor_of("numpy") is None


def test_no_module_imports_above_its_floor():
    bad = []
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT.parent).with_suffix("")
        module = ".".join(rel.parts).removesuffix(".__init__")
        floor = floor_of(module)
        if floor is None:
            continue
        package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
        for target in imports(path, package):
            if not target.startswith("bulletform"):
                continue
            to = floor_of(target)
            if (floor, target) in EXCEPTIONS:
                continue
            if to is None or to not in ALLOWED[floor]:
                bad.append(f"{module} ({floor}) imports {target} ({to or 'root/cli'})")
    assert not bad, "\n".join(bad)
