"""The folders are the architecture (docs/architecture.md): the import graph of gtrac_id,
read from the source, has no cycle, points only down the data flow, imports no private
name of another module, and imports gtrac_id's own modules at the top of a module except
where a command defers a heavy stage for start-up time."""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "gtrac_id"

#: The stages of the data flow, lowest first (docs/architecture.md): a module may import
#: its own layer and the layers below it, never one above.
LAYERS: tuple[tuple[str, ...], ...] = (
    # "": the package's __init__, which imports only errors (its API is loaded on first use)
    ("", "errors", "outputs", "kernels", "geo", "manifest", "argtypes"),
    ("can",),
    ("bus",),
    ("model",),
    ("decoding",),
    ("analysis",),
    ("sim",),
    ("fleet",),
    ("ident",),
    ("report", "export", "twin"),
    ("commands",),
    ("cli", "__main__"),
)

#: Where an import inside a function is the design: a command defers the stage it runs,
#: so that ``gtrac-id decode --help`` does not import CasADi or matplotlib; the package's
#: ``__init__`` loads its API on first use.  Elsewhere an own module is imported inside a
#: function only with its reason in a ``# deferred:`` comment on the import or the line
#: above it (an FMU that carries model/ alone, an optional dependency).
DEFERRING = ("gtrac_id.commands", "gtrac_id.cli", "gtrac_id.__main__")


def _defers(module: str) -> bool:
    return module == "gtrac_id" or any(module == d or module.startswith(d + ".") for d in DEFERRING)


@dataclass(frozen=True)
class Import:
    """One import of a gtrac_id module by another."""

    importer: str
    imported: str
    names: tuple[str, ...]
    line: int
    at_top: bool
    deferred: bool  # a "# deferred:" comment on the import or the line above gives the reason


def _module_names() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _module_names()


def _is_module(name: str) -> bool:
    """A module of gtrac_id: a source file, or the compiled kernels (``_ckernels*.so``)."""
    if name in MODULES:
        return True
    parts = name.split(".")
    folder = PACKAGE.joinpath(*parts[1:-1])
    return any(folder.glob(f"{parts[-1]}.*.so")) or any(folder.glob(f"{parts[-1]}.*.pyd"))


def _absolute(module: str, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".")
    if MODULES[module].name != "__init__.py":
        base = base[:-1]
    base = base[: len(base) - node.level + 1]
    return ".".join(base + ([node.module] if node.module else []))


def _top_level_nodes(tree: ast.Module) -> set[int]:
    """Statements run at import: the module's body, also inside if/try blocks there."""
    top: set[int] = set()
    stack = list(tree.body)
    while stack:
        node = stack.pop()
        top.add(id(node))
        if isinstance(node, (ast.If, ast.Try)):
            stack.extend(node.body + node.orelse + getattr(node, "finalbody", []))
            for handler in getattr(node, "handlers", []):
                stack.extend(handler.body)
    return top


def _imports() -> list[Import]:
    found = []
    for module, path in MODULES.items():
        text = path.read_text(encoding="utf-8")
        lines = text.splitlines()
        tree = ast.parse(text)
        top = _top_level_nodes(tree)

        def said(line: int) -> bool:
            return any("# deferred:" in lines[k] for k in (line - 2, line - 1) if 0 <= k < len(lines))

        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name.split(".")[0] == "gtrac_id":
                        found.append(Import(module, alias.name, (), node.lineno, id(node) in top, said(node.lineno)))
            elif isinstance(node, ast.ImportFrom):
                base = _absolute(module, node)
                if base.split(".")[0] != "gtrac_id":
                    continue
                plain = tuple(a.name for a in node.names if not _is_module(f"{base}.{a.name}"))
                if plain:
                    found.append(Import(module, base, plain, node.lineno, id(node) in top, said(node.lineno)))
                for alias in node.names:
                    if f"{base}.{alias.name}" in MODULES:  # a submodule imported by name
                        found.append(Import(module, f"{base}.{alias.name}", (), node.lineno, id(node) in top,
                                            said(node.lineno)))
    return [i for i in found if i.imported in MODULES and i.imported != i.importer]


IMPORTS = _imports()


def _layer(module: str) -> int:
    parts = module.split(".")
    stage = parts[1] if len(parts) > 1 else ""
    for i, names in enumerate(LAYERS):
        if stage in names:
            return i
    raise AssertionError(f"{module}: its package is in no layer of LAYERS (add it where it belongs)")


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(set(edges) | {w for ws in edges.values() for w in ws}):
        if v not in index:
            visit(v)
    return out


def test_every_package_is_in_a_layer():
    for module in MODULES:
        _layer(module)


def test_no_import_cycle():
    """Inside functions too: an import moved into a function still makes a cycle."""
    edges: dict[str, set[str]] = {}
    for i in IMPORTS:
        # a package's __init__ importing its own submodules is how a package shows its API
        if i.imported.startswith(i.importer + "."):
            continue
        edges.setdefault(i.importer, set()).add(i.imported)
    assert _cycles(edges) == []


def test_imports_point_down_the_data_flow():
    upward = [f"{i.importer}:{i.line} imports {i.imported}" for i in IMPORTS
              if _layer(i.imported) > _layer(i.importer)]
    assert upward == []


def test_no_private_name_is_imported_from_another_module():
    private = [f"{i.importer}:{i.line} imports {name} from {i.imported}" for i in IMPORTS for name in i.names
               if name.startswith("_") and not (name.startswith("__") and name.endswith("__"))]
    assert private == []


def test_own_modules_are_imported_at_the_top():
    """Only the command line defers a stage (start-up time of ``--help`` and ``decode``);
    elsewhere a deferred import says why (:data:`DEFERRING`)."""
    inner = [f"{i.importer}:{i.line} imports {i.imported} inside a function" for i in IMPORTS
             if not i.at_top and not i.deferred and not _defers(i.importer)]
    assert inner == []


def test_the_checks_can_fail():
    """A planted cycle is found, a chain is not; a planted upward import has a higher layer."""
    assert _cycles({"x": {"y"}, "y": {"z"}, "z": {"x"}, "w": {"x"}}) == [["x", "y", "z"]]
    assert _cycles({"x": {"y"}, "y": {"z"}}) == []
    assert _layer("gtrac_id.commands.fit") > _layer("gtrac_id.fleet.runner") > _layer("gtrac_id.can.dbc")


def test_ci_runs_every_file_with_slow_tests():
    """A test behind ``GTRAC_ID_SLOW_TESTS=1`` runs only where ``.ci/run``'s slow step
    names its file: a file of slow tests it does not name would never run."""
    tests = Path(__file__).resolve().parent
    ci = (tests.parent / ".ci" / "run").read_text()
    step = next(line for line in ci.splitlines() if "GTRAC_ID_SLOW_TESTS=1" in line and "pytest" in line)
    named = set(step.split())
    gated = sorted(p.relative_to(tests.parent).as_posix() for p in tests.glob("test_*.py")
                   if p.name != Path(__file__).name and "GTRAC_ID_SLOW_TESTS" in p.read_text())
    assert gated and [f for f in gated if f not in named] == []
