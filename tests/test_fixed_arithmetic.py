"""Races, exploration records and tables are the same double on any CPU and BLAS build.

Proved three ways, none touching OPENBLAS_CORETYPE or OPENBLAS_L2_SIZE (the machine's):

1. a static scan: no module on a path that decides a class, a point or a record calls
   BLAS (``dot``, ``@``, ``einsum``, ``linalg``, ...) or a numpy function that numpy
   dispatches by CPU feature and does not round correctly (``exp``, ``arctan2``, ...);
2. a pure-Python evaluation of the explorer's geometry (``pure_geometry.py``), equal bit
   for bit function by function and over a whole exploration;
3. subprocesses with numpy's SIMD dispatch switched off (``NPY_DISABLE_CPU_FEATURES``,
   the features numpy reports on this CPU) and with glibc's FMA variants of its math
   functions switched off (``GLIBC_TUNABLES``), giving the same races and records.
"""

from __future__ import annotations

import ast
import hashlib
import json
import math
import os
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import pure_geometry as pure
from sembas_client import ExplorerConfig, geometry, run
from sembas_client.nn_index import PointIndex
from sembas_client.shapes import Sphere
from sembas_client.volume import Envelope

ROOT = Path(__file__).resolve().parents[1]

#: The modules on the paths that decide a class (races), a point (the explorer) or a
#: record or table (volumes, Tables I and II). Left out, with the reason: the cvxpy
#: reference solver (planners/adjust_cvxpy.py: a numerical solver, accurate to ~1e-9,
#: not the default), the surrogates and SHAP (xgboost's sums), figures and the viewer
#: (pictures, nothing decided).
DECISION_MODULES = sorted(
    [p for p in (ROOT / "planners").glob("*.py") if p.name != "adjust_cvxpy.py"]
    + list((ROOT / "sim").glob("*.py"))
    + [p for p in (ROOT / "sembas_client").glob("*.py")]
    + [ROOT / "analysis" / name for name in ("tables.py", "paper.py")]
    + [ROOT / "analysis" / "campaigns" / name for name in ("grid.py", "campaign.py",
                                                           "volume_check.py", "explore.py")]
    + [ROOT / "analysis" / "present" / "report" / "volumes.py",
       ROOT / "planners" / "fixedmath.py"])

#: numpy functions that call BLAS or LAPACK, or sum in an order of their choosing.
BLAS = {"dot", "vdot", "inner", "matmul", "tensordot", "einsum", "einsum_path", "kron",
        "linalg", "cross", "convolve", "correlate", "polyval", "trapz", "trapezoid"}
#: numpy ufuncs that numpy may dispatch to SIMD code by CPU feature (numpy's own report:
#: numpy.lib.introspect.opt_func_info) and that do not round correctly: their last bits
#: differ from one CPU to another. Their C library versions (``math``) are used instead.
TRANSCENDENTAL = {"exp", "exp2", "expm1", "log", "log2", "log10", "log1p", "sin", "cos",
                  "tan", "arcsin", "arccos", "arctan", "arctan2", "sinh", "cosh", "tanh",
                  "arcsinh", "arccosh", "arctanh", "cbrt", "power", "float_power", "hypot",
                  "logaddexp", "logaddexp2", "deg2rad", "rad2deg", "sinc", "spacing"}
#: ufuncs numpy dispatches that are exact or correctly rounded on every CPU (IEEE 754:
#: +, -, *, /, sqrt; comparisons; min/max; rounding to integers; bit-level operations).
EXACT = {"add", "subtract", "multiply", "divide", "true_divide", "sqrt", "square",
         "reciprocal", "absolute", "negative", "positive", "maximum", "minimum", "fmax",
         "fmin", "equal", "not_equal", "less", "less_equal", "greater", "greater_equal",
         "isnan", "isinf", "isfinite", "signbit", "rint", "floor", "ceil", "trunc",
         "frexp", "ldexp", "argmax", "argmin", "conjugate", "copysign", "nextafter",
         "logical_and", "logical_or", "logical_xor", "logical_not", "bitwise_and",
         "bitwise_or", "bitwise_xor", "invert", "left_shift", "right_shift", "isnat",
         "floor_divide", "remainder", "fmod", "divmod", "sign", "heaviside", "modf", "gcd",
         "lcm", "clip", "_ones_like", "matvec", "vecmat", "vecdot"}
#: the C library's transcendental functions: glibc runs FMA variants of them on CPUs with
#: FMA, whose last bits differ from its SSE2 variants; racebound's fixedmath instead
LIBM = {"sin", "cos", "tan", "asin", "acos", "atan", "atan2", "exp", "expm1", "exp2", "log",
        "log2", "log10", "log1p", "pow", "hypot", "sinh", "cosh", "tanh", "asinh", "acosh",
        "atanh", "cbrt", "erf", "erfc", "gamma", "lgamma", "dist"}
#: a line carrying this comment is exempt (a value that decides nothing, said why)
EXEMPT = "# not on a decision path"


def banned_calls(source: str, filename: str = "<source>") -> list[str]:
    """``file:line: what`` for every banned call or operator in one module's source."""
    tree = ast.parse(source, filename)
    lines = source.splitlines()
    found = []
    numpy_names = {"np", "numpy"}
    for node in ast.walk(tree):
        what = None
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.MatMult):
            what = "@ (BLAS)"
        elif isinstance(node, ast.BinOp) and isinstance(node.op, ast.Pow):
            if not (isinstance(node.right, ast.Constant) and isinstance(node.right.value, int)):
                what = "** with a non-integer exponent (pow)"
        elif isinstance(node, ast.Attribute):
            base = node.value
            if isinstance(base, ast.Name) and base.id in numpy_names:
                if node.attr in BLAS:
                    what = f"np.{node.attr} (BLAS)"
                elif node.attr in TRANSCENDENTAL:
                    what = f"np.{node.attr} (dispatched by CPU)"
            elif isinstance(base, ast.Name) and base.id == "math" and node.attr in LIBM:
                what = f"math.{node.attr} (the C library's: fixedmath.{node.attr} instead)"
            elif node.attr == "dot" and isinstance(getattr(node, "ctx", None), ast.Load):
                what = ".dot (BLAS)"
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""])
            if any(n.startswith(("scipy.linalg", "scipy.spatial", "numpy.linalg"))
                   for n in names):
                what = f"import {', '.join(names)}"
        if what is not None and EXEMPT not in lines[node.lineno - 1]:
            found.append((node.lineno, getattr(node, "col_offset", 0), what))
    return [f"{filename}:{line}: {what}" for line, _, what in sorted(found)]


def test_the_decision_paths_call_no_blas_and_no_dispatched_transcendental() -> None:
    assert len(DECISION_MODULES) > 40
    found = [hit for path in DECISION_MODULES
             for hit in banned_calls(path.read_text(), str(path.relative_to(ROOT)))]
    assert found == []


def test_the_scan_sees_every_banned_form() -> None:
    source = "\n".join([
        "import numpy as np", "import scipy.spatial", "from numpy.linalg import norm",
        "a = np.dot(x, y)", "b = x @ y", "c = np.linalg.norm(x)", "d = x.dot(y)",
        "e = np.einsum('i,i', x, y)", "f = np.tensordot(w, c, axes=1)", "g = np.exp(x)",
        "h = np.arctan2(y, x)", "i = x ** 0.5", "j = x ** 2", "k = np.sqrt(x) + np.sin(y)",
        "n = math.atan2(y, x) + math.sqrt(x)", f"m = np.cos(x)  {EXEMPT}: a label"])
    hits = [h.split(": ", 1)[1] for h in banned_calls(source)]
    assert hits == ["import scipy.spatial", "import numpy.linalg", "np.dot (BLAS)",
                    "@ (BLAS)", "np.linalg (BLAS)", ".dot (BLAS)", "np.einsum (BLAS)",
                    "np.tensordot (BLAS)", "np.exp (dispatched by CPU)",
                    "np.arctan2 (dispatched by CPU)", "** with a non-integer exponent (pow)",
                    "np.sin (dispatched by CPU)",
                    "math.atan2 (the C library's: fixedmath.atan2 instead)"]


def test_every_function_numpy_dispatches_by_cpu_is_exact_or_banned() -> None:
    """numpy's own list of CPU-dispatched functions (float64): each is either correctly
    rounded everywhere (EXACT) or banned from the decision paths (TRANSCENDENTAL). A
    numpy that dispatches a new function fails here until it is classified."""
    introspect = pytest.importorskip(
        "numpy.lib.introspect", reason="numpy < 2.0 has no dispatch report "
                                       "(numpy.lib.introspect.opt_func_info): pip install "
                                       "'numpy>=2' to run this check")
    dispatched = set(introspect.opt_func_info(signature="float64|d"))
    assert "arctan2" in dispatched and "exp" in dispatched  # the report is the real one
    assert dispatched - EXACT - TRANSCENDENTAL == set()


# --- 2. a pure-Python evaluation of the same geometry ------------------------------

unit = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
vec3 = st.lists(unit, min_size=3, max_size=3).filter(lambda v: pure.norm(v) > 1e-6)
angles = st.floats(-math.pi, math.pi, allow_nan=False)


def _bits(values: object) -> list[str]:
    return [float(v).hex() for v in np.asarray(values, dtype=np.float64).ravel()]


@settings(max_examples=300, deadline=None)
@given(a=vec3, b=vec3, x=vec3, theta=angles)
def test_the_geometry_is_its_pure_python_evaluation(a, b, x, theta) -> None:
    assert geometry.dot(np.array(a), np.array(b)).hex() == pure.dot(a, b).hex()
    assert _bits(geometry.normalize(np.array(a))) == _bits(pure.normalize(a))
    if pure.norm(pure.sub(b, [pure.dot(b, pure.normalize(a)) * c
                              for c in pure.normalize(a)])) < 1e-6:
        return  # (nearly) parallel: no plane
    span = geometry.Span(np.array(a), np.array(b))
    u, w = pure.span(a, b)
    assert _bits(span.u) == _bits(u) and _bits(span.w) == _bits(w)
    assert _bits(span.rotate(np.array(x), theta)) == _bits(pure.rotate(u, w, x, theta))
    assert _bits(span.matrix(theta)) == _bits(pure.rotation_matrix(u, w, theta))
    assert (_bits(geometry.basis_aligned_with(np.array(a)))
            == _bits(pure.basis_aligned_with(a)))
    assert ([_bits(d) for d in geometry.cardinal_directions(np.array(a))]
            == [_bits(d) for d in pure.cardinal_directions(a)])


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(1, 60), k=st.integers(1, 4))
def test_nearest_points_and_volumes_are_their_pure_python_evaluation(seed, m, k) -> None:
    rng = np.random.default_rng(seed)
    points = rng.random((m, 3))
    points[rng.random(m) < 0.2] = points[0]  # exact ties: the lowest index wins
    normals = rng.normal(size=(m, 3))
    queries = rng.random((50, 3))
    index = PointIndex(3, capacity=1)
    for p in points:
        index.add(p)
    env = Envelope(points, normals, neighbours=k)
    got = env.predict(queries).tolist()
    want = [pure.predict(points.tolist(), normals.tolist(), q, k) for q in queries.tolist()]
    assert got == want
    for q in queries[:10]:
        assert index.nearest_distance(q).hex() == pure.nearest_distance(points.tolist(),
                                                                        q.tolist()).hex()
    sphere = Sphere(3, 0.3)
    assert ([sphere.classify(q) for q in queries]
            == [pure.sphere_classify(q, [0.5] * 3, 0.3) for q in queries.tolist()])


class _PureSpan:
    """geometry.Span computed by pure_geometry (arrays in, arrays out)."""

    def __init__(self, u, v) -> None:
        pu, pw = pure.span(np.asarray(u).tolist(), np.asarray(v).tolist())
        self.u, self.w = np.array(pu), np.array(pw)

    def rotate(self, x, theta):
        return np.array(pure.rotate(self.u.tolist(), self.w.tolist(),
                                    np.asarray(x).tolist(), theta))


class _PureIndex:
    def __init__(self, dims: int, capacity: int = 64) -> None:
        self.points: list[list[float]] = []

    def __len__(self) -> int:
        return len(self.points)

    def add(self, p) -> None:
        self.points.append(np.asarray(p, dtype=np.float64).tolist())

    def any_within(self, p, radius: float) -> bool:
        return bool(self.points) and pure.nearest_distance(self.points, p.tolist()) <= radius


def _pure_predict(self, p):
    pts = np.atleast_2d(np.asarray(p, dtype=np.float64)).tolist()
    if self.points.shape[0] == 0:
        return np.full(len(pts), self.empty_is_target)
    k = min(self.neighbours, self.points.shape[0])
    b, n = self.points.tolist(), self.normals.tolist()
    return np.array([pure.predict(b, n, q, k) for q in pts])


def _record_digest(record) -> str:
    h = hashlib.sha256()
    for s in record.samples:
        h.update(json.dumps([s.id, [float(c).hex() for c in s.point], bool(s.cls),
                             s.stage.value, bool(s.used)]).encode())
    return h.hexdigest()


def test_a_whole_exploration_is_its_pure_python_evaluation(monkeypatch) -> None:
    """The sphere golden explored with every geometric operation done by pure_geometry:
    the same record, point for point and bit for bit, and the same volume."""
    import sembas_client.adherers as adherers
    import sembas_client.mesh as mesh
    import sembas_client.refinement as refinement
    import sembas_client.surface_search as surface_search
    import sembas_client.volume as volume

    config = ExplorerConfig.with_lookahead(1, boundary_points=60)
    with_numpy = run(Sphere(3, 0.25).classify, config)

    def as_array(f):
        return lambda *args: np.array(f(*(np.asarray(a).tolist() if isinstance(a, np.ndarray)
                                          else a for a in args)))

    monkeypatch.setattr(adherers, "Span", _PureSpan)
    monkeypatch.setattr(adherers, "normalize", as_array(pure.normalize))
    monkeypatch.setattr(refinement, "normalize", as_array(pure.normalize))
    monkeypatch.setattr(surface_search, "normalize", as_array(pure.normalize))
    monkeypatch.setattr(surface_search, "norm", lambda v: pure.norm(np.asarray(v).tolist()))
    directions = lambda n: [np.array(d) for d in pure.cardinal_directions(n.tolist())]
    monkeypatch.setattr(mesh, "cardinal_directions", directions)
    monkeypatch.setattr(refinement, "cardinal_directions", directions)
    monkeypatch.setattr(mesh, "PointIndex", _PureIndex)
    monkeypatch.setattr(volume.Envelope, "predict", _pure_predict)
    classify = lambda p: pure.sphere_classify(np.asarray(p).tolist(), [0.5, 0.5, 0.5], 0.25)
    in_pure_python = run(classify, config)
    assert in_pure_python.sample_count == with_numpy.sample_count > 100
    assert _record_digest(in_pure_python) == _record_digest(with_numpy)
    assert in_pure_python.volume == with_numpy.volume


# --- 3. other CPU dispatch in subprocesses ----------------------------------------

PROBE = r'''
import hashlib, json, math, sys
import numpy as np
from numpy.lib.introspect import opt_func_info
import sim
from analysis.campaigns.explore import ExplorationSpec, in_process_classifier
from sembas_client import ExplorerConfig, run
from sembas_client.shapes import Sphere

def record_digest(record):
    h = hashlib.sha256()
    for s in record.samples:
        h.update(json.dumps([s.id, [float(c).hex() for c in s.point], bool(s.cls)]).encode())
    return [record.sample_count, h.hexdigest(), record.volume]

races = {}
for rules in ("authors", "corrected"):
    for planner in ("scalar", "vector"):
        for scenario, weights in (("inside_edge", (1.0, 0.25, 0.25)),
                                  ("close_tail", (0.5, 1.0, 0.75))):
            race = sim.run_race(scenario, planner, weights, rules=rules, features=True)
            races[f"{rules} {planner} {scenario}"] = hashlib.sha256(
                race.to_json().encode()).hexdigest()
spec = ExplorationSpec.of("inside_edge", "vector", "pass",
                          config=ExplorerConfig.with_lookahead(8, boundary_points=30),
                          features=False)
rng = np.random.default_rng(7)
x, y = rng.uniform(-40, 40, 20000), rng.uniform(-40, 40, 20000)
probes = {"np." + name: hashlib.sha256(f(x, y).tobytes()).hexdigest()
          for name, f in (("exp", lambda x, y: np.exp(-np.abs(x))),
                          ("sin", lambda x, y: np.sin(x)),
                          ("arctan2", np.arctan2))}
probes["math.sin"] = hashlib.sha256(repr([math.sin(v) for v in x.tolist()]).encode()).hexdigest()
print(json.dumps({
    "races": races,
    "sphere": record_digest(run(Sphere(3, 0.25).classify, ExplorerConfig())),
    "vector_inside_edge": record_digest(run(in_process_classifier(spec), spec.config,
                                            domain=spec.domain)),
    "dispatch": {k: v["dd" if "dd" in v else "ddd"]["current"]
                 for k, v in opt_func_info(func_name="^(exp|sin|arctan2)$",
                                           signature="float64|d").items()},
    "probes": probes,
}))
'''


def _probe(env_change: dict[str, str]) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NPY_", "GLIBC_TUNABLES"))}
    env.update(env_change)
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True,
                         env=env, timeout=600, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout)


@pytest.fixture(scope="module")
def here() -> dict:
    """The probe with this machine's own dispatch (the environment as it is)."""
    return _probe({})


def _found_features() -> list[str]:
    """The dispatchable CPU features numpy found here (numpy.show_runtime's "found")."""
    core = np._core._multiarray_umath  # type: ignore[attr-defined]
    return [f for f in core.__cpu_dispatch__ if core.__cpu_features__.get(f)]


def test_races_and_records_without_numpys_simd_dispatch(here) -> None:
    found = _found_features()
    if not found:
        pytest.skip("numpy found no SIMD features beyond its baseline on this CPU: "
                    "nothing to switch off (run on a CPU with AVX2 or AVX-512)")
    baseline = _probe({"NPY_DISABLE_CPU_FEATURES": " ".join(found)})
    assert all(v.startswith("baseline") for v in baseline["dispatch"].values()), baseline

    # the switch is real: some numpy transcendental moved in its last bits here ...
    moved = [k for k in ("np.exp", "np.sin", "np.arctan2")
             if here["dispatch"][k[3:]] != baseline["dispatch"][k[3:]]]
    if moved:
        assert any(here["probes"][k] != baseline["probes"][k] for k in moved)
    # ... and no race, record or volume did
    for key in ("races", "sphere", "vector_inside_edge"):
        assert baseline[key] == here[key], key


@pytest.mark.skipif(platform.system() != "Linux" or not platform.libc_ver()[0] == "glibc",
                    reason="GLIBC_TUNABLES selects glibc's math variants; this platform's "
                           "C library is not glibc (run on Linux with glibc to check it)")
def test_races_and_records_without_glibcs_fma_math_functions(here) -> None:
    """glibc runs FMA variants of sin, cos, exp, atan2, tan on CPUs with FMA; they differ
    from the SSE2 variants in the last bit for a few arguments in ten thousand (the probe
    shows it here). No race, record or volume moves with them."""
    without_fma = _probe({"GLIBC_TUNABLES": "glibc.cpu.hwcaps=-AVX2,-FMA,-FMA4,-AVX"})
    if without_fma["probes"]["math.sin"] == here["probes"]["math.sin"]:
        pytest.skip("math.sin is the same with glibc's FMA variants off: this CPU has no "
                    "FMA, or this glibc has no FMA variants (run on a CPU with FMA)")
    for key in ("races", "sphere", "vector_inside_edge"):
        assert without_fma[key] == here[key], key
