"""Surrogate models of the races and their SHAP explanations.

For each attacker planner and race-level target (pass, out of bounds and minimum
distance per race), a scikit-learn random forest is fitted on
the recorded features, scored on held-out races, and explained with SHAP's
TreeExplainer. The importance maths (entropy, heatmaps, by round) is in
:mod:`analysis.explain.importance`; this module only fits, explains and stores.

Compute is bounded by :class:`SurrogateSettings` (trees, depth, rows): on the paper's
grid the whole step takes well under the 3-minute budget.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import pandas as pd

import sim
from sim.case import LEGACY_RULES

from analysis.explain import importance as imp
from analysis.errors import AnalysisError
from analysis.explain.result import ShapResult
from analysis.explain.features import FeatureMatrix, wide_features
from analysis.progress import Progress
from analysis.rundir import RunDir, write_atomic
from analysis.tables import race_rules, rule_set_order

#: target -> (kind, description); each learns from one row per race. (The attacker's
#: chosen action per round is the surrogate pipelines' target: :mod:`.surrogates`.)
TARGETS: dict[str, tuple[str, str]] = {
    "pass": ("classification", "the attacker passed"),
    "out_of_bounds": ("classification", "the attacker left the track"),
    "min_distance": ("regression", "smallest distance between the cars (m)"),
}

#: Experiment number -> scenarios (None: all in the run). docs/model.md §6.3.
EXPERIMENTS: dict[int, tuple[str, ...] | None] = {1: tuple(sim.CENTERLINE_SCENARIOS), 2: None}

EXPLAIN_DIR = "explain"
EXPLAIN_FILE = "explanations.json"


@dataclass(frozen=True)
class SurrogateSettings:
    """Bounds on the surrogate and SHAP compute.

    Attributes:
        n_estimators: trees per forest.
        max_depth: tree depth limit (SHAP's cost grows with depth squared).
        min_samples_leaf: smallest leaf.
        test_fraction: share of races held out for the reported score (rows of one race
            never straddle train and test).
        max_train_rows: training rows kept (seeded subsample) beyond this.
        max_explain_rows: rows whose SHAP values are computed (seeded subsample).
        seed: seed of every split, subsample and forest.
        n_jobs: processes for fitting (None: CPU count).
        model: ``"forest"`` (random forest) or ``"tree"`` (one decision tree with the
            same depth, leaf and feature bounds; compared in ``bench/surrogates.py``).
        max_features: features tried per split. 0.3 measured better than "sqrt" here
            (action accuracy 0.90 vs 0.87 on the paper grid) and spreads importance less
            over correlated cost entries; None (all) is 5-10x slower for +0.01.
    """

    n_estimators: int = 60
    max_depth: int | None = 8
    min_samples_leaf: int = 3
    test_fraction: float = 0.25
    max_train_rows: int = 12_000
    max_explain_rows: int = 500
    seed: int = 0
    n_jobs: int | None = None
    max_features: float | str | None = 0.3
    model: str = "forest"


@dataclass
class Explanation(ShapResult):
    """One surrogate and what SHAP says about it.

    ``importance`` is mean |SHAP| per feature (classes averaged) over the explained
    rows; ``score`` is held-out accuracy (classification) or R^2 (regression) and
    ``baseline`` the majority-class share or 0.
    """

    planner: str
    target: str
    experiment: int
    kind: str
    score_name: str
    score: float
    baseline: float
    n_train: int
    n_test: int
    n_explained: int
    names: tuple[str, ...]
    importance: np.ndarray
    by_round: dict[int, float]
    seconds: float
    skipped: str | None = None
    rules: str = LEGACY_RULES  # explanations stored before rule sets name none

    def heatmaps(self, player: int = 1) -> dict[str, np.ndarray]:
        return imp.cost_entry_importance(self.names, self.importance, player=player)


@dataclass
class Fit:
    """What :func:`fit_and_explain` returns: scores, importances, per-row |SHAP|."""

    score_name: str
    score: float
    baseline: float
    n_train: int
    n_test: int
    importance: np.ndarray
    row_importance: np.ndarray
    explained_rows: np.ndarray
    model: Any = field(repr=False, default=None)


def fit_and_explain(X: np.ndarray, y: np.ndarray, kind: str, *,
                    groups: np.ndarray | None = None,
                    settings: SurrogateSettings = SurrogateSettings()) -> Fit:
    """Fit a random forest on ``X -> y``, score it on held-out groups, explain it.

    Args:
        X: (rows, features) matrix.
        y: targets: class labels (``kind="classification"``) or numbers (``"regression"``).
        groups: per-row group (race key); a group is never split between train and test.
        settings: compute bounds and seeds.

    Raises:
        AnalysisError: fewer than two classes (or a constant target), or too few rows.
    """
    import shap
    from sklearn.ensemble import RandomForestClassifier, RandomForestRegressor
    from sklearn.model_selection import GroupShuffleSplit
    from sklearn.tree import DecisionTreeClassifier, DecisionTreeRegressor

    X = np.asarray(X, dtype=np.float32)
    y = np.asarray(y)
    if len(X) != len(y) or len(X) < 8:
        raise AnalysisError(f"need at least 8 rows with targets, got {len(X)}")
    if kind == "classification" and len(np.unique(y)) < 2:
        raise AnalysisError(f"the target has a single class ({y.tolist()[0]!r}) in these races")
    if kind == "regression" and np.ptp(y.astype(float)) == 0:
        raise AnalysisError("the target is constant in these races")
    rng = np.random.default_rng(settings.seed)
    group_ids = np.arange(len(X)) if groups is None else np.asarray(groups)
    split = GroupShuffleSplit(1, test_size=settings.test_fraction, random_state=settings.seed)
    train, test = next(split.split(X, y, group_ids))
    if len(train) > settings.max_train_rows:
        train = np.sort(rng.choice(train, settings.max_train_rows, replace=False))
    common = dict(n_estimators=settings.n_estimators, max_depth=settings.max_depth,
                  min_samples_leaf=settings.min_samples_leaf, max_features=settings.max_features,
                  random_state=settings.seed, n_jobs=settings.n_jobs or os.cpu_count())
    if settings.model not in ("forest", "tree"):
        raise AnalysisError(f"unknown surrogate model {settings.model!r} (forest, tree)")
    if settings.model == "tree":
        common = {k: v for k, v in common.items() if k not in ("n_estimators", "n_jobs")}
    if kind == "classification":
        model: Any = (RandomForestClassifier(**common) if settings.model == "forest"
                      else DecisionTreeClassifier(**common))
        score_name = "accuracy"
    elif kind == "regression":
        model = (RandomForestRegressor(**common) if settings.model == "forest"
                 else DecisionTreeRegressor(**common))
        score_name = "R^2"
    else:
        raise AnalysisError(f"unknown surrogate kind {kind!r}")
    model.fit(X[train], y[train])
    score = float(model.score(X[test], y[test])) if len(test) else float("nan")
    if kind == "classification":
        _, counts = np.unique(y[test] if len(test) else y, return_counts=True)
        baseline = float(counts.max() / counts.sum())
    else:
        baseline = 0.0
    rows = np.arange(len(X))
    if len(rows) > settings.max_explain_rows:
        rows = np.sort(rng.choice(rows, settings.max_explain_rows, replace=False))
    values = shap.TreeExplainer(model).shap_values(X[rows], check_additivity=False)
    return Fit(score_name, score, baseline, len(train), len(test),
               imp.mean_abs_shap(values), imp.row_abs_shap(values), rows, model)


def _experiment_keys(races: pd.DataFrame, planner: str, experiment: int, rules: str
                     ) -> np.ndarray:
    scen = EXPERIMENTS[experiment]
    mask = (races["planner"].astype(str) == planner) & (race_rules(races) == rules)
    if scen is not None:
        mask &= races["scenario"].astype(str).isin(scen)
    return np.sort(races.loc[mask, "key"].to_numpy().astype(str))  # order-independent fits


def race_level_matrix(wide: FeatureMatrix, races: pd.DataFrame, keys: np.ndarray
                      ) -> tuple[np.ndarray, tuple[str, ...], pd.DataFrame]:
    """Per-race rows for ``keys``: the weights (``theta*``) then every wide feature."""
    index = {k: i for i, k in enumerate(wide.keys)}
    pick = np.array([index[k] for k in keys], dtype=np.int64)
    sub = races.set_index("key").loc[keys]
    theta_cols = sorted(c for c in races.columns if c.startswith("theta"))
    X = np.hstack([sub[theta_cols].to_numpy(np.float32), wide.X[pick]])
    return X, (*theta_cols, *wide.names), sub


def explain_run(run_dir: str | os.PathLike[str], *, planners: Sequence[str] | None = None,
                targets: Sequence[str] = tuple(TARGETS),
                settings: SurrogateSettings = SurrogateSettings(),
                log: Callable[[str], None] | None = None,
                progress: bool = False) -> list[Explanation]:
    """Fit and explain every (rule set, planner, target) of a grid run, on experiment 2
    (all spawns). ``progress`` draws a bar over the fits on stderr."""
    run = RunDir.open(run_dir, create=False)
    races = run.read("races")
    if not run.has("features"):
        raise AnalysisError(f"{run.path} has no features table (was the grid run with "
                            "--no-features?)")
    unknown = [t for t in targets if t not in TARGETS]
    if unknown:
        raise AnalysisError(f"unknown target(s) {unknown}; known: {', '.join(TARGETS)}")
    say = log or (lambda _msg: None)
    planners = list(planners or dict.fromkeys(races["planner"].astype(str)))
    wide = wide_features(run)
    out: list[Explanation] = []
    experiment = 2
    jobs = [(rules, planner, target) for rules in rule_set_order(race_rules(races))
            for planner in planners for target in targets]
    bar = Progress(len(jobs), "race-level surrogates", enabled=progress)
    try:
        for rules, planner, target in jobs:
            kind, _ = TARGETS[target]
            keys = _experiment_keys(races, planner, experiment, rules)
            bar.update(0)
            start = time.perf_counter()
            X, names, sub = race_level_matrix(wide, races, keys)
            column = {"pass": "passed", "out_of_bounds": "out_of_bounds",
                      "min_distance": "min_distance"}[target]
            y = sub[column].to_numpy()
            try:
                fit = fit_and_explain(X, y, kind, settings=settings)
            except AnalysisError as exc:
                out.append(Explanation(planner, target, experiment, kind, "", float("nan"),
                                       float("nan"), 0, 0, 0, tuple(names),
                                       np.zeros(len(names)), {},
                                       time.perf_counter() - start, str(exc), rules))
                say(f"explain {rules} {planner} {target} exp{experiment}: skipped ({exc})")
                bar.update()
                continue
            by_round = imp.importance_by_round(names, fit.importance)
            exp = Explanation(planner, target, experiment, kind, fit.score_name, fit.score,
                              fit.baseline, fit.n_train, fit.n_test,
                              len(fit.explained_rows), tuple(names), fit.importance,
                              by_round, time.perf_counter() - start, rules=rules)
            out.append(exp)
            bar.update()
            say(f"explain {rules} {planner} {target} exp{experiment}: {fit.score_name} "
                f"{fit.score:.3f} (baseline {fit.baseline:.3f}), entropy "
                f"{exp.entropy:.3f} nats, {exp.seconds:.1f} s")
    finally:
        bar.close()
    return out


def save_explanations(run_dir: str | os.PathLike[str], explanations: Sequence[Explanation],
                      settings: SurrogateSettings, races: int) -> Path:
    folder = Path(run_dir) / EXPLAIN_DIR
    folder.mkdir(exist_ok=True)
    return write_atomic(folder / EXPLAIN_FILE, json.dumps({
        "settings": asdict(settings), "races": races,
        "explanations": [e.to_json() for e in explanations]}))


def load_explanations(run_dir: str | os.PathLike[str]
                      ) -> tuple[list[Explanation], dict[str, Any]] | None:
    """Stored explanations and their metadata, or ``None`` when there are none."""
    path = Path(run_dir) / EXPLAIN_DIR / EXPLAIN_FILE
    if not path.exists():
        return None
    data = json.loads(path.read_text())
    return [Explanation.from_json(e) for e in data["explanations"]], {
        "settings": data["settings"], "races": data["races"]}
