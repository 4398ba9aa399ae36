"""The CLI as a newcomer meets it (issue 15), each through a subprocess as a user runs it."""

from __future__ import annotations

import json
import os
import re
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

import sim

from server_support import ServerThread
from cli_support import racebound

pytestmark = pytest.mark.timeout(300)

ROOT = Path(__file__).resolve().parents[1]
SMALL = ("--planner", "scalar", "--boundary-points", "12", "--max-gs", "60")


def one_line_error(out: subprocess.CompletedProcess[str], command: str) -> str:
    assert out.returncode == 2, out
    assert "Traceback" not in out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"racebound {command}: error:"), lines
    return lines[0]


# ------------------------------------------------------------------------- README


def readme_commands() -> list[tuple[str, str]]:
    rows = re.findall(r"^\| `(racebound [^`]+)` \|(.*)$", (ROOT / "README.md").read_text(),
                      re.M)
    assert len(rows) >= 9
    return rows


@pytest.mark.parametrize("row,text", readme_commands())
def test_readme_command_table_names_every_required_argument(row, text):
    words = row.split()[1:]
    command = [w for w in words if not w.isupper()]
    out = racebound(*command, "--help")
    assert out.returncode == 0, out.stderr
    usage = " ".join(out.stdout.split("\n\n")[0].split())
    # Required positionals: the upper-case words of the usage outside [...] groups.
    while "[" in usage:
        usage = re.sub(r"\[[^\[\]]*\]", "", usage)
    tokens = usage.split()
    required = [w.rstrip(".") for i, w in enumerate(tokens)
                if re.fullmatch(r"[A-Z_]+(\.\.\.)?", w) and not tokens[i - 1].startswith("-")]
    for name in required:  # positionals: in the command as written
        assert any(w.isupper() and (w in name or name in w) for w in words), (row, required)
    for option in (w for w in tokens if w.startswith("--")):  # required options
        assert option in text, (row, option)


def test_grid_as_the_readme_writes_it_runs(tmp_path):
    out = racebound("grid", str(tmp_path / "run"), "--size", "2", "--scenarios",
                    "inside_edge", "--planners", "scalar", "--no-features", "--no-progress")
    assert out.returncode == 0, out.stderr
    assert "Table I" in out.stdout


def test_argparse_errors_are_one_line():
    line = one_line_error(racebound("grid"), "grid")
    assert "RUN_DIR" in line and "--help" in line
    one_line_error(racebound("explore", "--max-gs", "many"), "explore")
    one_line_error(racebound("explore", "--frobnicate"), "explore")


# ------------------------------------------------------------------------ explore


def test_explore_progress_files_modes_and_a_finished_out(tmp_path):
    out_dir = tmp_path / "out"
    # 40 boundary points: long enough for several progress lines (stderr is a pipe).
    out = racebound("explore", *SMALL[:2], "--boundary-points", "60", "--out", str(out_dir))
    assert out.returncode == 0, out.stderr
    lines = [ln for ln in out.stderr.splitlines() if ln.startswith("inside_edge-scalar-pass-authors |")]
    stamps = [float(ln.rsplit("|", 1)[1].split()[0]) for ln in lines]
    assert len(lines) >= 2 and stamps == sorted(stamps)
    assert all(b - a <= 3.5 for a, b in zip(stamps, stamps[1:])), stamps  # every ~2 s
    assert "look-ahead 8" in out.stderr.splitlines()[0]  # says what it does at once
    # every phase shown is explained; the last line is the finished one
    phases = [ln.split("| phase ", 1)[1].split(" |", 1)[0] for ln in lines if "| phase " in ln]
    assert phases[-1] == "DONE (done)", phases
    assert set(phases) <= {"GS (global search)", "SS (surface search)",
                           "BE (boundary exploration)", "DONE (done)"}, phases
    assert "GS global search" in " ".join(racebound("explore", "--help").stdout.split())
    listed = [ln.strip() for ln in out.stdout.splitlines() if ln.startswith("    ")]
    assert any(p.endswith(".meta.json") for p in listed)
    for p in listed:
        assert Path(p).exists()
    for path in out_dir.glob("*.json"):
        mode = stat.S_IMODE(path.stat().st_mode)
        assert mode & 0o044 == 0o044, f"{path.name} is {oct(mode)}"  # umask 022: 0644
    # Re-running the finished --out says so and runs nothing.
    again = racebound("explore", *SMALL[:2], "--boundary-points", "60", "--out", str(out_dir))
    assert again.returncode == 0
    assert "already complete" in again.stdout and "nothing to run" in again.stdout
    assert "samples" not in again.stderr  # no progress: nothing was replayed
    other = racebound("explore", *SMALL[:2], "--boundary-points", "61", "--out", str(out_dir))
    assert "other parameters" in one_line_error(other, "explore")


def test_ctrl_c_says_how_to_resume_and_the_state_is_listed(tmp_path):
    out_dir = tmp_path / "out"
    # Its own process group, signalled as a whole: what Ctrl-C in a terminal does.
    # far more boundary points than the default, so the run is still going when the
    # signal lands however fast the machine is
    proc = subprocess.Popen([sys.executable, "-m", "analysis", "explore", "--planner", "scalar",
                             "--boundary-points", "5000", "--out", str(out_dir)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    assert proc.stderr is not None
    seen = []
    for line in proc.stderr:
        seen.append(line)
        if "| phase BE" in line:
            break
    os.killpg(proc.pid, signal.SIGINT)
    rest, err = proc.communicate(timeout=60)
    text = "".join(seen) + err
    assert proc.returncode == 130, text
    assert "Traceback" not in text
    assert "interrupted" in err and f"--out {out_dir} to resume" in err
    state = out_dir / "inside_edge-scalar-pass-authors.state.json"
    assert state.exists() and json.loads(state.read_text())["samples"]
    # A summary of the unfinished exploration lists its state file (library level: the
    # command itself resumes instead).
    from analysis.campaigns.explore import ExplorationSpec, files_of, summary
    from sembas_client.io import load_record

    record = load_record(out_dir / "inside_edge-scalar-pass-authors.exploration.json")
    files = files_of(out_dir, "inside_edge-scalar-pass-authors")
    from dataclasses import replace

    spec = ExplorationSpec.of(planner="scalar")
    spec = replace(spec, config=replace(spec.config, boundary_points=5000))
    text = summary(spec, record, files, None, None)
    assert str(state) in text and "resumable" in text


@pytest.mark.parametrize("delay", [0.5, 1.0])
def test_ctrl_c_while_starting_is_one_line(tmp_path, delay):
    proc = subprocess.Popen([sys.executable, "-m", "analysis", "explore", "--planner", "scalar",
                             "--out", str(tmp_path / "out")], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    time.sleep(delay)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "interrupted" in err


INTERRUPTED_IN_EXEC = """
import sys
import analysis.cli as cli
def interrupted(argv):  # a Ctrl-C that lands in code run by exec() of a string, as an
    exec("raise KeyboardInterrupt")  # import that builds a dataclass does
def handled(argv):  # the same, handled by the command itself
    try:
        interrupted(argv)
    except KeyboardInterrupt:
        print("interrupted; resume with ...", file=sys.stderr)
        return 130
cli._main = {"interrupted": interrupted, "handled": handled}[sys.argv[1]]
sys.exit(cli.main([]))
"""


@pytest.mark.parametrize("where", ["interrupted", "handled"])
def test_a_ctrl_c_inside_exec_still_exits_130(where, tmp_path):
    # Run as a module, as `python -m analysis` is: CPython 3.11 would otherwise end the
    # process by SIGINT (-2), see settle_interrupt.
    (tmp_path / "interrupted_in_exec.py").write_text(INTERRUPTED_IN_EXEC)
    out = subprocess.run([sys.executable, "-m", "interrupted_in_exec", where], cwd=tmp_path,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 130, out
    assert "interrupted" in out.stderr and "Traceback" not in out.stderr


def test_a_ctrl_c_while_the_race_processes_start_is_not_lost():
    # SIGINT is ignored while the fork server is spawned (it must inherit that); one
    # arriving meanwhile is held back and interrupts the command right after.
    code = ("import os, signal, multiprocessing.forkserver as fs\n"
            "from analysis.farm.warmup import start_race_processes\n"
            "fs.ensure_running = lambda: os.kill(os.getpid(), signal.SIGINT)\n"
            "try:\n    start_race_processes()\nexcept KeyboardInterrupt:\n"
            "    print('interrupted after the spawn')\nelse:\n    print('lost')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60)
    assert out.stdout.strip() == "interrupted after the spawn", out


def test_explore_spreads_over_every_given_server(tmp_path):
    with ServerThread(tmp_path / "a.sqlite", workers=1) as a, \
            ServerThread(tmp_path / "b.sqlite", workers=1) as b:
        urls = {a.url, b.url}
        out = racebound("explore", *SMALL, "--server", a.url, "--server", b.url, "--quiet",
                        "--out", str(tmp_path / "out"))
    assert out.returncode == 0, out.stderr
    answered = {m[0]: int(m[1]) for m in re.findall(r"server (\S+): (\d+) answered", out.stdout)}
    assert set(answered) == urls
    assert min(answered.values()) >= sum(answered.values()) // 4, answered  # a fair share


# --------------------------------------------------------------- other commands


def test_samples_export_of_an_unknown_exploration_says_so(tmp_path):
    out_dir = tmp_path / "out"
    assert racebound("explore", *SMALL, "--quiet", "--out", str(out_dir)).returncode == 0
    target = tmp_path / "x.csv"
    out = racebound("samples", "export", "--store", str(out_dir / "samples.sqlite"),
                    "--format", "csv", "--out", str(target), "--exploration", "nope")
    assert "no samples of exploration 'nope'" in one_line_error(out, "samples")
    assert not target.exists()
    good = racebound("samples", "export", "--store", str(out_dir / "samples.sqlite"),
                     "--format", "csv", "--out", str(target), "--exploration",
                     "inside_edge-scalar-pass-authors")
    assert good.returncode == 0 and target.stat().st_size > 0


def test_bridge_help_lists_no_option_the_rust_sembas_controls():
    text = racebound("bridge", "--help").stdout
    for option in ("--max-gs", "--boundary-points", "--jump-distance", "--max-samples",
                   "--seed", "--sampler", "--lookahead", "--workers"):
        assert option not in text, option
    for option in ("--scenario", "--planner", "--metric", "--server", "--host", "--port"):
        assert option in text


def test_race_output_explains_passed_and_lead_fraction():
    out = racebound("race", "--planner", "scalar")
    assert out.returncode == 0
    assert "at some step" in out.stdout and "at whose start" in out.stdout


def test_campaign_progress_counts_samples_and_table_two_notes_a_budget_cut(tmp_path):
    out = racebound("campaign", str(tmp_path / "run"), "--scenarios", "inside_edge",
                    "--planners", "scalar,vector", "--metrics", "pass", "--boundary-points",
                    "6", "--max-gs", "60", "--max-samples", "20")
    assert out.returncode == 0, out.stderr
    progress = [ln for ln in out.stderr.splitlines() if ln.startswith("campaign |")]
    total = int(re.search(r"explorations 0/(\d+) done", progress[0]).group(1))
    before_any_ended = [int(re.search(r"samples (\d+)", ln).group(1)) for ln in progress
                        if "explorations 0/" in ln]
    assert max(before_any_ended) > 0  # samples move before any exploration ends
    assert f"explorations {total}/{total} done" in progress[-1]
    assert "cut by --max-samples" in out.stdout


def test_farm_up_says_how_to_stop_it(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "analysis", "farm", "up", "--servers", "1",
                             "--workers-per-server", "1", "--dir", str(tmp_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ})
    assert proc.stdout is not None
    lines = []
    try:
        for line in proc.stdout:
            lines.append(line)
            if "Ctrl-C" in line or len(lines) > 50:
                break
    finally:
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=60)
    assert any("Ctrl-C" in ln and "kill -TERM" in ln for ln in lines), lines
    assert proc.returncode == 0


def test_explore_refuses_to_resume_a_state_of_the_older_arithmetic(tmp_path):
    """An unfinished exploration saved by the arithmetic before issue 23: one line naming
    the file and what to do, exit 2, and the file is kept."""
    from analysis.cli import build_parser
    from analysis.cli.explore import spec_of
    from analysis.campaigns.explore import exploration_files
    from sembas_client import Explorer

    args = build_parser("explore").parse_args(["explore", *SMALL, "--out", "out"])
    spec = spec_of(args)
    state = Explorer(spec.config, spec.domain).to_state()
    del state["arithmetic"]  # as the older code wrote it
    path = exploration_files(tmp_path / "out", spec.name)["state"]
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps(state))
    out = racebound("explore", *SMALL, "--out", "out", cwd=tmp_path, timeout=120)
    line = one_line_error(out, "explore")
    assert str(Path("out") / path.name) in line and "cannot be resumed exactly" in line
    assert "the arithmetic before fixed-order sums" in line
    assert json.loads(path.read_text()) == state


def test_an_unknown_kernel_set_is_one_line_naming_the_variable(tmp_path):
    out = racebound("race", "--weights", "1,0.25,0.25", cwd=tmp_path,
                    env={**os.environ, "RACEBOUND_KERNELS": "fast"})
    line = one_line_error(out, "race")
    assert "RACEBOUND_KERNELS='fast': expected one of auto, c, reference (or unset)" in line


def _never_installed(tmp_path, *command, kernels=None):
    """Run racebound from a copy of the sources without the compiled kernels, put on the
    path instead of installed (as a fresh checkout would be), leaving out this machine's
    editable install, which would find them."""
    import shutil

    for package in ("planners", "sim", "server", "sembas_client", "analysis"):
        if not (tmp_path / package).exists():
            shutil.copytree(ROOT / package, tmp_path / package,
                            ignore=shutil.ignore_patterns("*.so", "__pycache__"))
    code = ("import sys; sys.meta_path[:] = [f for f in sys.meta_path "
            "if '__editable__' not in getattr(f, '__module__', '')]; "
            "from analysis.cli import main; sys.exit(main(sys.argv[1:]))")
    env = dict(os.environ, PYTHONPATH=str(tmp_path))
    env.pop("RACEBOUND_KERNELS", None)
    if kernels is not None:
        env["RACEBOUND_KERNELS"] = kernels
    return subprocess.run([sys.executable, "-c", code, *command], capture_output=True,
                          text=True, timeout=120, cwd=tmp_path, env=env)


def test_a_source_tree_never_installed_races_on_the_reference_kernels(tmp_path):
    """Without the compiled kernels racebound runs on their references, and says so."""
    version = _never_installed(tmp_path, "--version")
    assert version.returncode == 0, version
    assert version.stdout.splitlines()[1] == "kernels: reference (planners, sim: pure Python, slower)"
    race = _never_installed(tmp_path, "race", "--weights", "1,0.25,0.25", "--json")
    assert race.returncode == 0, race
    assert json.loads(race.stdout)["classifications"] == sim.run_race(
        "inside_edge", "scalar", (1, 0.25, 0.25)).classifications


@pytest.mark.parametrize("command", [("race", "--weights", "1,0.25,0.25"),
                                     ("explore", *SMALL, "--out", "out")])
def test_asking_for_c_kernels_that_are_not_built_says_how_to_build_them(tmp_path, command):
    """RACEBOUND_KERNELS=c where the C was not built: one line naming the variable and
    how to build them, exit 2."""
    out = _never_installed(tmp_path, *command, kernels="c")
    assert out.returncode == 2, out
    assert "Traceback" not in out.stderr
    [line] = out.stderr.strip().splitlines()
    assert line.startswith(f"racebound {command[0]}: error: RACEBOUND_KERNELS=c: the C "
                           "kernels of planners are not built")
    assert "install racebound with a C compiler" in line
