"""Run the ``racebound`` CLI (``python -m analysis``) as a real subprocess."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any


def racebound(*args: str, cwd: Path | str | None = None, env: dict[str, str] | None = None,
              timeout: float = 240) -> subprocess.CompletedProcess[str]:
    """``racebound ARGS`` run to completion, its output captured as text; ``env`` (when
    given) is the whole environment; ``timeout`` (s) only bounds a hang."""
    return subprocess.run([sys.executable, "-m", "analysis", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=cwd, env=env)


def serve_in_background(server: Any) -> Any:
    """Start ``server`` (a ``socketserver`` server, e.g. the viewer's) on a daemon thread;
    returns it (its ``stop()`` or ``shutdown()`` ends the loop)."""
    import threading

    threading.Thread(target=server.serve_forever, name="test-serve", daemon=True).start()
    return server
