"""One public class name, one class: no two modules of racebound's five packages define
a public class of the same name (``from server.store import Sample`` and ``from
sembas_client import Sample`` once named two different things, and so did three
``ConfigError``s). Checked on the source, class by class."""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OURS = ("planners", "sim", "server", "sembas_client", "analysis")

def public_classes(root: Path, packages: tuple[str, ...] = OURS) -> dict[str, list[str]]:
    """Module-level public classes (no leading underscore) of the packages under ``root``:
    name -> the files defining it (relative, sorted)."""
    found: dict[str, list[str]] = defaultdict(list)
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            for node in ast.parse(path.read_text(), str(path)).body:
                if isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
                    found[node.name].append(path.relative_to(root).as_posix())
    return {name: sorted(files) for name, files in found.items()}


def clashes(root: Path, packages: tuple[str, ...] = OURS) -> dict[str, list[str]]:
    """The public class names defined in more than one module, with those modules."""
    return {name: files for name, files in public_classes(root, packages).items()
            if len(files) > 1}


def test_no_public_class_name_is_defined_twice() -> None:
    assert clashes(ROOT) == {}


def test_the_check_finds_a_clash_across_packages(tmp_path: Path) -> None:
    for package, source in (
            ("planners", "class Sample:\n    class Inner: ...\n"),
            ("server", "class Sample(Exception): ...\nclass _Private: ...\n"),
            ("sim", "def f():\n    class Sample: ...\nclass _Private: ...\n"),
            ("analysis/sub", "class Sample: ...\nclass Unique: ...\nclass Inner: ...\n")):
        (tmp_path / package).mkdir(parents=True)
        (tmp_path / package / "m.py").write_text(source)
    (tmp_path / "sembas_client").mkdir()
    (tmp_path / "other").mkdir()  # not one of the packages: never read
    (tmp_path / "other" / "m.py").write_text("class Unique: ...\n")
    # Inner is nested in planners (not module level), _Private is private, the Sample
    # inside a function is local: only the module-level Samples clash.
    assert clashes(tmp_path) == {"Sample": ["analysis/sub/m.py", "planners/m.py",
                                            "server/m.py"]}
    assert sorted(public_classes(tmp_path)) == ["Inner", "Sample", "Unique"]
