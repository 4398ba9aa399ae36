"""Run the ``racebound`` CLI (``python -m analysis``) as a real subprocess."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path


def racebound(*args: str, cwd: Path | str | None = None, env: dict[str, str] | None = None,
              timeout: float = 240) -> subprocess.CompletedProcess[str]:
    """``racebound ARGS`` run to completion, its output captured as text; ``env`` (when
    given) is the whole environment; ``timeout`` (s) only bounds a hang."""
    return subprocess.run([sys.executable, "-m", "analysis", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=cwd, env=env)
