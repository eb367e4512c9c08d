"""The house rules, checked on the source: imports only point down the layers.

    gcs.errors, gcs.jsonable          (base: imported by anything)
    gcs.core                          pure math (numpy in, arrays and dataclasses out)
    gcs.mission, gcs.preflight        mission files and the preflight certificate
    gcs.mavlink                       the shared MAVLink layer (framing, modes, signing, validation)
    gcs.bridge | sim | gcs.simulation the ground station | the simulated fleet | the offline loop
    gcs.report                        figures of recorded flights (uses gcs.simulation)
    gcs.cli                           the command line

A module may import its own layer and the layers below it; ``sim`` and ``gcs.bridge`` never
import each other; nothing imports ``gcs.cli``; the core does no I/O and no MAVLink.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

LAYERS = [                      # (package prefix, rank); the longest matching prefix wins
    ("gcs.errors", 0), ("gcs.jsonable", 0),
    ("gcs.core", 1),
    ("gcs.mission", 2), ("gcs.preflight", 2),
    ("gcs.mavlink", 3),
    ("gcs.bridge", 4), ("sim", 4), ("gcs.simulation", 4),
    ("gcs.report", 5),
    ("gcs.cli", 6),
]
#: same-rank packages that must not import each other
APART = [{"gcs.bridge", "sim", "gcs.simulation"}]
#: third-party modules the pure core must not import
CORE_FORBIDDEN = ("pymavlink", "mavsdk", "socket", "asyncio", "selectors", "subprocess", "yaml", "matplotlib")


def _modules():
    for top in ("gcs", "sim"):
        for p in sorted((ROOT / top).rglob("*.py")):
            rel = p.relative_to(ROOT).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            yield ".".join(parts), p


def _package(mod: str) -> str:
    if mod == "gcs":                             # the root package: a module map, imports nothing
        return "gcs.errors"
    best = max((pfx for pfx, _ in LAYERS if mod == pfx or mod.startswith(pfx + ".")), key=len, default=None)
    assert best is not None, f"module {mod} belongs to no layer: add it to LAYERS"
    return best


def _rank(mod: str) -> int:
    return dict(LAYERS)[_package(mod)]


def _imports(path: Path, mod: str):
    tree = ast.parse(path.read_text())
    is_pkg = path.name == "__init__.py"
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = mod.split(".") if is_pkg else mod.split(".")[:-1]
                base = base[:len(base) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            yield name, node.lineno
            for a in node.names:                 # from pkg import submodule
                yield f"{name}.{a.name}", node.lineno


MODULES = list(_modules())


@pytest.mark.parametrize("mod, path", MODULES, ids=[m for m, _ in MODULES])
def test_imports_point_down(mod, path):
    r = _rank(mod)
    own = _package(mod)
    bad = []
    for name, line in _imports(path, mod):
        top = name.split(".")[0]
        if top not in ("gcs", "sim"):
            if own == "gcs.core" and top in CORE_FORBIDDEN:
                bad.append(f"line {line}: the pure core imports {name}")
            continue
        try:
            target = _package(name)
        except AssertionError:
            continue                             # 'from gcs import x' where x is a symbol, handled by its module
        if target == own:
            continue
        if target == "gcs.cli":
            bad.append(f"line {line}: imports the CLI ({name})")
        elif _rank(name) > r:
            bad.append(f"line {line}: imports {name} from a higher layer ({target})")
        elif any({own, target} <= group for group in APART):
            bad.append(f"line {line}: {own} imports {target} (they must share a lower layer instead)")
    assert not bad, f"{mod}: " + "; ".join(bad)


def test_every_module_has_a_docstring():
    missing = [m for m, p in MODULES if not ast.get_docstring(ast.parse(p.read_text()))
               and p.name != "__init__.py" or "TODO docstring" in (ast.get_docstring(ast.parse(p.read_text())) or "")]
    assert not missing, "modules without a docstring: " + ", ".join(missing)
