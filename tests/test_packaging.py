"""One import name (issue 28): a wheel and an editable install both give ``racebound.*``
and nothing else, though the five folders stand at the repository's root."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from importlib import metadata
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OLD = ("planners", "sim", "server", "sembas_client", "analysis")

#: Run from outside the tree, so only the install (not the current directory) is seen.
PROBE = """
import importlib.util, json
import racebound, racebound.sim, racebound.analysis.cli
print(json.dumps({"old": [n for n in %r if importlib.util.find_spec(n) is not None],
                  "racebound": racebound.__file__, "sim": racebound.sim.__file__}))
""" % (OLD,)


def _editable_checkout() -> Path | None:
    """The checkout racebound is installed from in editable mode, if it is (a build's
    ``racebound.egg-info`` in the current directory is another distribution: passed over)."""
    for dist in metadata.distributions(name="racebound"):
        info = json.loads(dist.read_text("direct_url.json") or "{}")
        if info.get("dir_info", {}).get("editable"):
            return Path(info["url"].removeprefix("file://"))
    return None


def _isolation() -> list[str]:
    """pip's build isolation off when this interpreter's setuptools can build racebound
    (pyproject.toml's ext-modules need 74.1; quicker, and no download), else on: a new
    virtualenv's bundled setuptools (65.x) cannot, and pip then fetches the backend
    pyproject.toml names, as ``pip install`` did."""
    try:
        version = metadata.version("setuptools")
    except metadata.PackageNotFoundError:
        return []
    parts = [int(p) if p.isdigit() else 0 for p in version.split(".")[:2]]
    return ["--no-build-isolation"] if tuple(parts) >= (74, 1) else []


def test_the_wheel_holds_racebound_and_nothing_else(tmp_path: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps",
                          *_isolation(), "--wheel-dir", str(tmp_path), str(ROOT)],
                         capture_output=True, text=True, timeout=600,
                         env={**os.environ, "PIP_DISABLE_PIP_VERSION_CHECK": "1"})
    assert out.returncode == 0, out.stderr
    (wheel,) = tmp_path.glob("racebound-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"racebound"}
    for package in OLD:  # each folder installed under racebound/
        assert f"racebound/{package}/__init__.py" in names
    assert "racebound/__main__.py" in names
    if shutil.which(os.environ.get("CC", "cc")):  # the C kernels, under their new names
        for package in ("planners", "sim"):
            assert any(n.startswith(f"racebound/{package}/_kernels.") and n.endswith(".so")
                       for n in names), package
    entry = next(n for n in names if n.endswith(".dist-info/entry_points.txt"))
    assert "racebound = racebound.analysis.cli:main" in zipfile.ZipFile(wheel).read(
        entry).decode()


def test_the_editable_install_maps_racebound_and_no_old_name(tmp_path: Path) -> None:
    checkout = _editable_checkout()
    if checkout is None:
        pytest.skip("racebound is not installed in editable mode here")
    out = subprocess.run([sys.executable, "-c", PROBE], cwd=tmp_path, capture_output=True,
                         text=True, timeout=120,
                         env={k: v for k, v in os.environ.items() if k != "PYTHONPATH"})
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout)
    assert got["old"] == []
    assert Path(got["sim"]).resolve() == (checkout / "sim" / "__init__.py").resolve()
    assert Path(got["racebound"]).resolve() == (checkout / "racebound" / "__init__.py")


def test_python_m_racebound_is_the_command(tmp_path: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "racebound", "--version"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("racebound ")


def test_the_checkout_links_each_folder_under_racebound() -> None:
    # Tools that read the tree (mypy, editors) and a run from the root see the package
    # the mapping installs: racebound/NAME is a relative link to the root's NAME.
    for package in OLD:
        link = ROOT / "racebound" / package
        assert link.is_symlink() and os.readlink(link) == f"../{package}"
