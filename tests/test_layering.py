"""Dependencies point one way (the design card): planners <- sim <- server <- analysis,
and sembas_client knows only the wire format and the one module of elementary functions
(planners.fixedmath: racebound's exp, sin, cos, tan, atan2, the same double on every CPU,
which the explorer's rotations need too). Checked on the source, import by import."""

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


def imports_of(path: Path) -> set[str]:
    """Absolute modules of ours that one file imports (relative imports stay inside)."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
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
    bad.write_text("from sim import wire, run_race\nimport server.app\nfrom .x import y\n")
    found = imports_of(bad)
    assert found == {"sim.wire", "sim.run_race", "server.app"}
    assert [m for m in sorted(found) if not allowed("sembas_client", m)] == [
        "server.app", "sim.run_race"]
