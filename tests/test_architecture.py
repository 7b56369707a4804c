"""The package's layering (docs/architecture.md), checked on the source.

Every import of every module of ``src/stlqp`` (also those inside functions;
imports under ``if TYPE_CHECKING:`` are for type checkers only and are not
counted) must go to the same layer or a lower one, the module graph must have
no cycle, and no module may import a private name (``_x``) of another.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "stlqp"

#: Layer of each top-level part of the package, lowest first (docs/architecture.md).
LAYERS: dict[str, int] = {
    "core": 0,
    "sets": 1,
    "models": 1,
    "data": 2,
    "control": 3,
    "logic": 4,
    "sim": 4,
    "plan": 5,
    "io": 6,
    "pipeline": 7,
    "paper": 8,
    "sweep": 8,
    "sweep_params": 8,
    "sweep_chunk": 8,
    "sweep_store": 8,
    "sweep_dask": 8,
    "sweep_report": 8,
    "cli": 9,
}


def _module_name(path: Path) -> str:
    parts = ("stlqp",) + path.relative_to(SRC).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imports(path: Path) -> list[tuple[str, tuple[str, ...], int]]:
    """(imported module, imported names, line) of every runtime import of stlqp modules in ``path``."""
    tree = ast.parse(path.read_text())
    skipped: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and _is_type_checking(node):
            skipped.update(id(n) for child in node.body for n in ast.walk(child))
    out = []
    for node in ast.walk(tree):
        if id(node) in skipped:
            continue
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("stlqp"):
            assert node.level == 0, f"{path}:{node.lineno}: relative import"
            out.append((node.module, tuple(a.name for a in node.names), node.lineno))
        elif isinstance(node, ast.Import):
            out += [(a.name, (), node.lineno) for a in node.names if a.name.startswith("stlqp")]
    return out


def _layer(module: str) -> int | None:
    parts = module.split(".")
    return LAYERS.get(parts[1]) if len(parts) > 1 else None


MODULES = {_module_name(p): p for p in sorted(SRC.rglob("*.py"))}


def _resolve(module: str, names: tuple[str, ...]) -> list[str]:
    """The modules an import statement loads (``from stlqp.control import formulations`` loads the subpackage)."""
    targets = [module]
    targets += [f"{module}.{n}" for n in names if f"{module}.{n}" in MODULES]
    return targets


def test_every_part_of_the_package_has_a_layer():
    for module in MODULES:
        if module != "stlqp":
            assert _layer(module) is not None, f"{module}: add its part to LAYERS and docs/architecture.md"


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_go_down_or_sideways(module):
    if module == "stlqp":  # the public face loads its names lazily
        return
    own = _layer(module)
    for target, _names, line in _imports(MODULES[module]):
        layer = _layer(target)
        assert layer is not None and layer <= own, (
            f"{MODULES[module]}:{line}: {module} (layer {own}) imports {target} (layer {layer})"
        )


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_private_name_is_imported_from_another_module(module):
    for target, names, line in _imports(MODULES[module]):
        private = [n for n in names if n.startswith("_") and not n.endswith("__")]
        assert not private, f"{MODULES[module]}:{line}: imports private {private} from {target}"


def test_the_module_graph_has_no_cycle():
    graph = {
        m: {t for target, names, _ in _imports(p) for t in _resolve(target, names) if t in MODULES and t != m}
        for m, p in MODULES.items()
        if m != "stlqp"
    }
    state: dict[str, int] = {}  # 1 visiting, 2 done

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for n in sorted(graph.get(m, ())):
            if state.get(n) == 1:
                cycle = path[path.index(n) :] + [n] if n in path else [m, n]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if n not in state:
                visit(n, path + [n])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])


def test_the_public_face_names_exist():
    import stlqp

    for name in stlqp.__all__:
        assert getattr(stlqp, name) is not None
