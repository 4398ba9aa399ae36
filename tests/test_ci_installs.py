"""``.ci/installs`` (run by ``.ci/run`` before the farm): both installs outside the source
tree, the wheel on the C kernels and an install without a compiler on the reference
kernels. It runs in CI (minutes); here, that it is wired and says what it checks."""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_ci_runs_both_installs_before_the_farm() -> None:
    script = ROOT / ".ci" / "installs"
    assert os.access(script, os.X_OK)
    assert subprocess.run(["bash", "-n", str(script)], capture_output=True).returncode == 0
    commands = [ln.strip() for ln in (ROOT / ".ci" / "run").read_text().splitlines()
                if ln.strip() and not ln.lstrip().startswith("#")]
    assert commands.index(".ci/installs") < commands.index(".ci/farm")
    assert commands.index("python3 -m pytest -q") < commands.index(".ci/installs")
    text = script.read_text()
    assert re.search(r"^CC=false .*pip install", text, re.M)  # no compiler: skipped, not failed
    assert "pip wheel" in text and "_kernels*.so" in text
    assert 'check_install "$WORK/venv-wheel" c' in text
    assert 'check_install "$WORK/venv-nocc" reference' in text
    for job in ("racebound\" --version", "racebound\" race", "racebound\" explore",
                "tests/test_kernels.py"):
        assert job in text
