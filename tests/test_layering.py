"""Dependencies point one way (the design card): planners <- sim <- server <- analysis,
and sembas_client knows only the wire format and the one module of elementary functions
(planners.fixedmath: racebound's exp, sin, cos, tan, atan2, the same double on every CPU,
which the explorer's rotations need too). Inside ``analysis`` the rooms point one way too
(:data:`ROOMS`), and no module of the five packages imports itself back through others.
Checked on the source, import by import: module-level and function-local imports alike
(only a ``typing.TYPE_CHECKING`` block, which never runs, is left out)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OURS = ("planners", "sim", "server", "sembas_client", "analysis")
#: package -> the modules of ours it may import (a package name allows all of it)
ALLOWED: dict[str, tuple[str, ...]] = {
    "planners": (),
    "sim": ("planners",),
    "server": ("planners", "sim"),
    "sembas_client": ("planners.fixedmath", "sim.wire"),
    "analysis": ("planners", "sim", "server", "sembas_client"),
}
#: The rooms of ``analysis`` -> the rooms each may import (besides itself and the other
#: packages ALLOWED gives analysis). ``base`` is the modules at the top of the package
#: (errors, progress, the paper's figures, result tables, run directories): every room
#: reads them. ``campaigns`` run races and record them, ``explain`` fits and explains
#: what was recorded, ``farm`` orchestrates server processes: none of them knows the
#: others. ``present`` draws what campaigns recorded and explain found (reading their
#: records); ``cli`` is on top of everything.
ROOMS: dict[str, tuple[str, ...]] = {
    "base": (),
    "campaigns": ("base",),
    "explain": ("base",),
    "farm": ("base",),
    "present": ("base", "campaigns", "explain"),
    "cli": ("base", "campaigns", "explain", "farm", "present"),
    "__main__": ("cli",),
}


def _runs(node: ast.If) -> bool:
    """False for ``if TYPE_CHECKING:`` (or ``typing.TYPE_CHECKING``): never executed."""
    test = node.test
    name = test.id if isinstance(test, ast.Name) else \
        test.attr if isinstance(test, ast.Attribute) else None
    return name != "TYPE_CHECKING"


def _import_nodes(tree: ast.AST) -> list[ast.Import | ast.ImportFrom]:
    found: list[ast.Import | ast.ImportFrom] = []
    todo = [tree]
    while todo:
        node = todo.pop()
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            found.append(node)
        children = list(ast.iter_child_nodes(node))
        if isinstance(node, ast.If) and not _runs(node):
            children = list(node.orelse)
        todo.extend(children)
    return found


def imports_of(path: Path) -> set[str]:
    """Absolute modules of ours that one file imports (relative imports stay inside)."""
    found: set[str] = set()
    for node in _import_nodes(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif node.level == 0 and node.module:
            names = [node.module]
            if node.module in OURS:  # "from sim import wire" imports sim.wire
                names = [f"{node.module}.{alias.name}" for alias in node.names]
        else:
            continue
        found.update(n for n in names if n.split(".")[0] in OURS)
    return found


def allowed(package: str, module: str) -> bool:
    if module.split(".")[0] == package:
        return True
    return any(module == a or module.startswith(a + ".") for a in ALLOWED[package])


@pytest.mark.parametrize("package", OURS)
def test_a_package_imports_only_the_layers_below_it(package: str) -> None:
    wrong = sorted(f"{path.relative_to(ROOT)}: {module}"
                   for path in (ROOT / package).rglob("*.py")
                   for module in imports_of(path) if not allowed(package, module))
    assert wrong == []


def test_the_check_sees_a_wrong_import(tmp_path: Path) -> None:
    bad = tmp_path / "bad.py"
    bad.write_text("from sim import wire, run_race\nimport server.app\nfrom .x import y\n"
                   "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import server.x\n"
                   "def f():\n    import server.store\n")
    found = imports_of(bad)
    assert found == {"sim.wire", "sim.run_race", "server.app", "server.store"}
    assert [m for m in sorted(found) if not allowed("sembas_client", m)] == [
        "server.app", "server.store", "sim.run_race"]


# ------------------------------------------------------------------ the module graph


def module_files(root: Path, packages: tuple[str, ...] = OURS) -> dict[str, Path]:
    """Dotted module name -> its file, for every module of ``packages`` under ``root``."""
    out: dict[str, Path] = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def import_graph(files: dict[str, Path]) -> dict[str, set[str]]:
    """Module -> the modules of ``files`` it imports (at module level or in a function),
    relative imports resolved. ``from p import x`` imports the module ``p.x`` when there
    is one, else ``p``; importing ``a.b.c`` from outside package ``a.b`` also runs
    ``a.b`` (and ``a``), so those count as imported too."""
    graph: dict[str, set[str]] = {}
    for name, path in files.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        targets: set[str] = set()
        for node in _import_nodes(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                wanted = [alias.name for alias in node.names]
            else:
                if node.level:
                    base = package.split(".")[:len(package.split(".")) - node.level + 1]
                    module = ".".join(base + ([node.module] if node.module else []))
                else:
                    module = node.module or ""
                wanted = [f"{module}.{a.name}" if f"{module}.{a.name}" in files else module
                          for a in node.names]
            for target in wanted:
                while target and target not in files:
                    target = target.rpartition(".")[0]
                while target:
                    if target != name and not (name + ".").startswith(target + "."):
                        targets.add(target)
                    target = target.rpartition(".")[0]
        graph[name] = targets
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import circles: each strongly connected set of two or more modules, sorted
    (Tarjan's algorithm, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                group = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    group.append(member)
                    if member == node:
                        break
                if len(group) > 1:
                    found.append(sorted(group))
    return sorted(found)


def test_no_module_imports_itself_back() -> None:
    assert cycles(import_graph(module_files(ROOT))) == []


def test_the_check_finds_a_planted_circle(tmp_path: Path) -> None:
    pkg = tmp_path / "analysis"
    (pkg / "report").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "campaign.py").write_text("def tables():\n    from .report.volumes import t\n")
    (pkg / "report" / "__init__.py").write_text("from analysis.campaign import tables\n")
    (pkg / "report" / "volumes.py").write_text("t = 1\n")
    (pkg / "a.py").write_text("from typing import TYPE_CHECKING\nfrom . import b\n"
                              "if TYPE_CHECKING:\n    from . import c\n")
    (pkg / "b.py").write_text("import analysis.a\n")
    (pkg / "c.py").write_text("from analysis import a\n")
    graph = import_graph(module_files(tmp_path, ("analysis",)))
    # campaign -> report.volumes runs report/__init__, which imports campaign;
    # a <-> b at module level; c -> a only (a's import of c never runs)
    assert cycles(graph) == [["analysis.a", "analysis.b"],
                             ["analysis.campaign", "analysis.report"]]


# ------------------------------------------------------------------ rooms of analysis


def room_of(module: str) -> str:
    """The room of a module of ``analysis``: its first part below ``analysis`` when that
    is a room, else ``base``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in ROOMS else "base"


def room_errors(files: dict[str, Path]) -> list[str]:
    graph = import_graph(files)
    return sorted(f"{module} ({room_of(module)}) imports {target} ({room_of(target)})"
                  for module, targets in graph.items() if module.startswith("analysis.")
                  for target in targets if target.startswith("analysis.")
                  and room_of(target) != room_of(module)
                  and room_of(target) not in ROOMS[room_of(module)])


def test_the_rooms_of_analysis_import_only_the_rooms_below_them() -> None:
    assert room_errors(module_files(ROOT, ("analysis",))) == []


def test_the_room_check_sees_a_wrong_import(tmp_path: Path) -> None:
    for folder in ("analysis/explain", "analysis/present"):
        (tmp_path / folder).mkdir(parents=True)
        (tmp_path / folder / "__init__.py").write_text("")
    (tmp_path / "analysis" / "__init__.py").write_text("")
    (tmp_path / "analysis" / "errors.py").write_text("")
    (tmp_path / "analysis" / "explain" / "fit.py").write_text(
        "from analysis.errors import E\ndef f():\n    from analysis.present import view\n")
    (tmp_path / "analysis" / "present" / "view.py").write_text(
        "from analysis.explain.fit import f\n")
    assert room_errors(module_files(tmp_path, ("analysis",))) == [
        "analysis.explain.fit (explain) imports analysis.present (present)",
        "analysis.explain.fit (explain) imports analysis.present.view (present)"]
