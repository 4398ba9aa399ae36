"""The ``racebound`` dispatcher: lazy start-up, and library errors as one line."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from cli_support import racebound

LOADED = """
import json, sys
from racebound.analysis.cli import main
try:
    main(sys.argv[1:])
except SystemExit:
    pass
print(json.dumps(sorted(m for m in sys.modules if m.split(".")[0] == "numpy"
                        or m.split(".")[:2][-1] in ("analysis", "planners", "server",
                                                    "sembas_client"))))
"""


def loaded_by(*args: str) -> list[str]:
    out = subprocess.run([sys.executable, "-c", LOADED, *args], capture_output=True,
                         text=True, timeout=120)
    return list(json.loads(out.stdout.strip().splitlines()[-1]))


def test_help_loads_no_command_and_a_command_only_its_own():
    assert loaded_by("--help") == ["racebound.analysis", "racebound.analysis.cli"]
    race = loaded_by("race", "--help")
    commands = {m for m in race if m.startswith("racebound.analysis.cli.")}
    assert commands == {"racebound.analysis.cli.race", "racebound.analysis.cli.args"}
    assert not any(m.split(".")[1] in ("server", "sembas_client") for m in race)


@pytest.mark.parametrize("args,message", [
    # FarmError (analysis's tree), raised by the library class Farm
    (["farm", "up", "--store", "x.sqlite", "--postgres"], "not both"),
    # RunDirError: a file where a run directory should be
    (["campaign", __file__, "--scenarios", "inside_edge"], __file__),
    # a UsageError; and nothing is created where the user did not expect it
    (["serve", "--port", "0", "--store", "no/such/dir/x.sqlite"], "no directory no/such/dir"),
])
def test_library_errors_are_one_line_with_exit_code_2(args, message, tmp_path):
    out = racebound(*args, cwd=tmp_path)
    assert out.returncode == 2, out
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"racebound {args[0]}: error:"), lines
    assert message in lines[0]
    assert list(tmp_path.iterdir()) == []
