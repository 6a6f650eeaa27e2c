"""The layering of docs/architecture.md, enforced: a package imports only from its own
layer or below, and private modules are imported only inside their own package."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "semloc"

#: Lowest first. A module may import from its own layer and every layer below it.
LAYERS: tuple[tuple[str, ...], ...] = (
    (
        "semloc.errors",
        "semloc.io",
        "semloc.geo",
        "semloc.signals",
        "semloc.verbosity",
        "semloc.hardware",
        "semloc",
    ),
    ("semloc.data",),  # the two data contracts: GeoImageTable, descriptor stores
    ("semloc.models", "semloc.descriptors"),
    ("semloc.retrieval",),
    ("semloc.reporting",),
    ("semloc.training",),  # losses, mining, distributed helpers: no Lightning module
    ("semloc.tasks",),  # the LightningModules and their task-level steps
    ("semloc.callbacks",),
    ("semloc.fit",),  # the LightningCLI entry point: tasks + callbacks + datamodule
    ("semloc.weak",),
    ("semloc.zoo", "semloc.pipeline", "semloc.evaluation"),
    ("semloc.cli", "semloc.__main__"),
)
ROOT_MODULES = {
    "__init__",
    "__main__",
    "cli",
    "errors",
    "io",
    "geo",
    "signals",
    "verbosity",
    "hardware",
}


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _layer(module: str) -> int:
    """Index of the layer of the longest matching unit (``semloc`` itself matches last)."""
    best, length = None, -1
    for i, units in enumerate(LAYERS):
        for unit in units:
            if (module == unit or module.startswith(unit + ".")) and len(unit) > length:
                best, length = i, len(unit)
    assert best is not None, f"{module} belongs to no layer of docs/architecture.md"
    return best


def _imports(path: Path) -> list[tuple[int, str]]:
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            found += [(node.lineno, n) for n in names if n.split(".")[0] == "semloc"]
        elif isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.startswith("semloc")]
    return found


def _known(name: str) -> str:
    """The longest prefix of ``name`` that is a module or package of semloc."""
    parts = name.split(".")
    while len(parts) > 1:
        rel = PACKAGE.parent.joinpath(*parts)
        if rel.with_suffix(".py").is_file() or (rel / "__init__.py").is_file():
            return ".".join(parts)
        parts.pop()
    return "semloc"


def test_no_module_imports_from_a_higher_layer() -> None:
    violations = []
    for path in sorted(PACKAGE.rglob("*.py")):
        mine = _module_name(path)
        for line, name in _imports(path):
            target = _known(name)
            if _layer(target) > _layer(mine):
                violations.append(f"{path.relative_to(PACKAGE.parent)}:{line} {mine} -> {target}")
    violations = sorted(set(violations))
    assert not violations, "imports against the layering:\n" + "\n".join(violations)


def test_private_modules_are_imported_only_inside_their_package() -> None:
    violations = []
    for path in sorted(PACKAGE.rglob("*.py")):
        mine = _module_name(path)
        for line, name in _imports(path):
            target = _known(name)
            private = [i for i, part in enumerate(target.split(".")) if part.startswith("_")]
            if private and not mine.startswith(".".join(target.split(".")[: private[0]]) + "."):
                violations.append(f"{path.relative_to(PACKAGE.parent)}:{line} -> {target}")
    assert not violations, "private modules imported from outside:\n" + "\n".join(violations)


def test_the_package_root_holds_only_the_listed_modules() -> None:
    assert {p.stem for p in PACKAGE.glob("*.py")} <= ROOT_MODULES


def test_layers_of_known_modules() -> None:
    assert _layer("semloc.data.table") < _layer("semloc.retrieval.list_fusion.rules")
    assert _layer("semloc.cli") == len(LAYERS) - 1
    assert _layer("semloc.io") == 0 and _layer("semloc") == 0
    assert _layer("semloc.data.descriptor_store") < _layer("semloc.descriptors.baselines")
    training_side = ["semloc.training.losses", "semloc.tasks.fusion", "semloc.callbacks.interrupt"]
    layers = [_layer(m) for m in (*training_side, "semloc.fit.lightning_cli")]
    assert layers == sorted(set(layers)), "training < tasks < callbacks < fit"
    assert _layer("semloc.signals") == 0


def _import_graph() -> dict[str, set[str]]:
    """Module -> the semloc modules it imports (anywhere in its body, lazy imports too)."""
    graph: dict[str, set[str]] = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        mine = _module_name(path)
        targets = {_known(name) for _, name in _imports(path)}
        graph[mine] = {t for t in targets if t != mine and t != "semloc"}
    return graph


def test_no_import_cycle() -> None:
    """No module reaches itself through imports (a package's ``__init__`` re-exporting
    its own modules excepted: that is the package, not a cycle between two jobs)."""
    graph = _import_graph()
    for module, targets in graph.items():  # a package's __init__ may import its children
        graph[module] = {t for t in targets if not t.startswith(module + ".")}
    state: dict[str, int] = {}
    cycles: list[str] = []

    def visit(module: str, stack: list[str]) -> None:
        state[module] = 1
        for target in sorted(graph.get(module, ())):
            if state.get(target) == 1:
                cycles.append(" -> ".join([*stack[stack.index(target) :], target]))
            elif target not in state:
                visit(target, [*stack, target])
        state[module] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


#: The modules outside ``semloc/data/`` that read a table's raw DataFrame, each named in
#: docs/architecture.md ("Contracts"): pandas computations of weak supervision.
RAW_TABLE_READERS = {
    "semloc/weak/_common.py",
    "semloc/weak/predict.py",
    "semloc/weak/retrain_sets.py",
    "semloc/weak/select.py",
}


def test_raw_table_access_outside_the_data_layer_is_only_where_the_docs_say() -> None:
    readers = set()
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).as_posix()
        if rel.startswith("semloc/data/"):
            continue
        tree = ast.parse(path.read_text())
        if any(isinstance(n, ast.Attribute) and n.attr == "df" for n in ast.walk(tree)):
            readers.add(rel)
    assert readers == RAW_TABLE_READERS
    docs = (PACKAGE.parent / "docs" / "architecture.md").read_text()
    assert all(f"`{rel.removeprefix('semloc/')}`" in docs for rel in RAW_TABLE_READERS)


def test_the_module_map_of_the_docs_names_every_module() -> None:
    docs = (PACKAGE.parent / "docs" / "architecture.md").read_text()
    module_map = docs[docs.index("## Module map") : docs.index("## Contracts")]
    missing = sorted(
        path.relative_to(PACKAGE).as_posix()
        for path in PACKAGE.rglob("*.py")
        if path.name != "__init__.py" and path.name not in module_map
    )
    assert not missing, f"modules missing from the module map of docs/architecture.md: {missing}"
