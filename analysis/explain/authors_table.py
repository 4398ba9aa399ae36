"""The authors' per-round table (docs/authors.md §5): built from racebound's
races exactly as the authors' code logs it, or read from a table they published, with
the variants the corrections of their pipeline need.

As logged, a row holds both cars' weights, the defender's action, both action-space
sizes, the defender's A, B, C and the attacker's (rows = the car's own actions,
row-major), then both cars' states (defender first) one simulation step (dt) into the
round, after each car has started its chosen action, in the authors' screen units; in
experiment 2 the scenario code and the planner flag follow. The target ``action2`` is
the attacker's chosen action.

racebound's features table stores the states at the round's start; the one-step states
are derived here, when a table is built (one dynamics step with each car's chosen
action), so stored records, feature blobs and fingerprints are those of before. From a
published table the states at the round's start are derived the other way: the previous
row's one-step states rolled on to the end of their round with that row's actions (the
scenario's spawn for round 1).

Twins: at the speed limit hold and accelerate drive the same motion, so two action
indices name one motion. ``RoundTable.lowest_twin`` names each row's chosen motion once:
the lowest index among the attacker's actions whose roll-outs from the round's start
coincide with the chosen one's.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import pandas as pd

import sim
from sim.config import RaceConfig
from sim.dynamics import STATE_FIELDS, action_table, rollout

from analysis.errors import AnalysisError, ImportFormatError
from analysis.explain.features import ATTACKER, DEFENDER, RoundTable

#: The authors' screen: 10 px = 1 m, track centre at (700, 425) px (their 1400 x 850
#: window's centre), same axes as ours. Their cost table stores states in these units.
AUTHORS_PX_PER_M = 10.0
AUTHORS_CENTRE_PX = (700.0, 425.0)
#: Spawn codes of the authors' scenario column: 0 close_tail, 1 far_tail, 2 inside_edge,
#: 3 outside_edge (checked on their published table).
AUTHORS_SCENARIO_CODES = ("close_tail", "far_tail", "inside_edge", "outside_edge")
AUTHORS_STATE_FIELDS = ("x", "y", "v", "phi", "b")
#: Column names of the authors' table that are not features or that experiment 2 adds.
TARGET_COLUMN = "action2"
SCENARIO_COLUMN = "Scenario"
PLANNER_COLUMN = "P2 Vector Cost"
#: Where a row's states are taken: ``logged`` one step into the round (the authors'
#: table), ``start`` at the round's start (what the decision was made from).
STATE_TIMES = ("logged", "start")
#: Where the authors published their per-round tables: planner -> repository and path
#: (the companion repository of the paper's figures; only the vector table is there).
PUBLISHED_TABLES = {"vector": "the authors' repository toazbenj/scenario_visualization, "
                              "data/grid_search/vector/cost_stats_vec_cleaned.feather"}
#: The ``rules`` of results read from a table the authors published.
PUBLISHED = "published"
#: Experiment -> scenario codes of its rows (docs/model.md §6.3: experiment 1 uses the
#: centerline spawns).
EXPERIMENT_CODES = {1: (0, 1), 2: (0, 1, 2, 3)}


def authors_feature_names(objectives: Sequence[str], *, experiment: int, n: int = 9
                          ) -> tuple[tuple[str, ...], tuple[str | None, ...]]:
    """The authors' column order (docs/authors.md §5.3) without the target
    ``action2``, and the car of each column (their 1 = defender, 2 = attacker)."""
    if len(objectives) != 3:
        raise AnalysisError(f"the authors' table has three objectives (A, B, C); this run "
                            f"has {len(objectives)} ({', '.join(objectives)})")
    if experiment not in EXPERIMENT_CODES:
        raise AnalysisError(f"experiment {experiment}: the authors ran experiments 1 and 2")
    names: list[str] = []
    cars: list[str | None] = []

    def add(items: Sequence[str], car: str | None) -> None:
        names.extend(items)
        cars.extend([car] * len(items))

    add(["Theta_a1", "Theta_b1", "Theta_c1"], DEFENDER)
    add(["Theta_a2", "Theta_b2", "Theta_c2"], ATTACKER)
    add(["action1", "Action_space1"], DEFENDER)
    add(["Action_space2"], ATTACKER)
    for player, car in ((1, DEFENDER), (2, ATTACKER)):
        for letter in "ABC":
            add([f"{letter}{player}_{i}_{j}" for i in range(1, n + 1)
                 for j in range(1, n + 1)], car)
    for player, car in ((1, DEFENDER), (2, ATTACKER)):
        add([f"State{player}_{f}" for f in AUTHORS_STATE_FIELDS], car)
    if experiment == 2:
        add([SCENARIO_COLUMN], None)
        add([PLANNER_COLUMN], ATTACKER)
    return tuple(names), tuple(cars)


def authors_state_units(states: np.ndarray) -> np.ndarray:
    """(rows, 5) states (x, y, v, phi, beta) in m, m/s, rad relative to the track centre
    -> the authors' screen units: px (absolute screen position), px/s, rad, rad."""
    out = np.array(states, dtype=np.float64, copy=True)
    out[:, 0] = AUTHORS_CENTRE_PX[0] + AUTHORS_PX_PER_M * out[:, 0]
    out[:, 1] = AUTHORS_CENTRE_PX[1] + AUTHORS_PX_PER_M * out[:, 1]
    out[:, 2] = AUTHORS_PX_PER_M * out[:, 2]
    return out


def si_state_units(states: np.ndarray) -> np.ndarray:
    """The inverse of :func:`authors_state_units`."""
    out = np.array(states, dtype=np.float64, copy=True)
    out[:, 0] = (out[:, 0] - AUTHORS_CENTRE_PX[0]) / AUTHORS_PX_PER_M
    out[:, 1] = (out[:, 1] - AUTHORS_CENTRE_PX[1]) / AUTHORS_PX_PER_M
    out[:, 2] = out[:, 2] / AUTHORS_PX_PER_M
    return out


def _advance(states: np.ndarray, actions: np.ndarray, v_max: float, steps: int,
             config: RaceConfig) -> np.ndarray:
    """(rows, 5) states (SI) moved ``steps`` dynamics steps with each row's action: the
    race's own roll-out kernel, so a state is the one the race computed."""
    accel, steer = action_table(config)
    out = np.empty((len(states), 5))
    for i, (state, k) in enumerate(zip(np.asarray(states, dtype=np.float64),
                                       np.asarray(actions, dtype=np.int64))):
        out[i] = rollout(state, accel[k:k + 1], steer[k:k + 1], v_max, steps, config.dt,
                         config.vehicle).final[0]
    return out


def first_step_states(states: np.ndarray, actions: np.ndarray, v_max: float,
                      config: RaceConfig = sim.DEFAULT_CONFIG) -> np.ndarray:
    """Each round-start state (SI, (rows, 5)) one dynamics step (dt) on with its row's
    action: where the authors' code logs the round."""
    return _advance(states, actions, v_max, 1, config)


def lowest_twins(states: np.ndarray, actions: np.ndarray, v_max: float,
                 config: RaceConfig = sim.DEFAULT_CONFIG, tolerance: float = 0.0
                 ) -> np.ndarray:
    """Per row, the lowest action index whose roll-out over the round from the
    round-start state (``states``, SI units) coincides with the chosen action's: every
    position (m), heading (rad) and final state component within ``tolerance`` of it.
    Hold and accelerate at the speed limit (and slow down and hold at a standstill)
    drive one motion.

    ``tolerance`` 0 (exact) suits states racebound computed; states read back from a
    table stored to a few decimals need a little (:data:`PUBLISHED_TWIN_TOLERANCE`).
    """
    accel, steer = action_table(config)
    out = np.empty(len(states), dtype=np.int64)
    for i, (state, k) in enumerate(zip(np.asarray(states, dtype=np.float64),
                                       np.asarray(actions, dtype=np.int64))):
        roll = rollout(state, accel, steer, v_max, config.steps_per_round, config.dt,
                       config.vehicle)
        gap = np.maximum.reduce([np.abs(roll.points - roll.points[k]).max(axis=(1, 2)),
                                 np.abs(roll.headings - roll.headings[k]).max(axis=1),
                                 np.abs(roll.final - roll.final[k]).max(axis=1)])
        out[i] = int(np.argmax(gap <= tolerance))
    return out


#: Twins in a published table: its states are stored to about 1e-6 of their units
#: (4e-5 px seen), so a speed at the limit reads back up to ~1e-7 m/s below it and the
#: two roll-outs part by < 1e-6 m; the closest distinct motions (speeds 0.01 m/s apart)
#: part by ~0.02 m. 1e-4 m lies far from both.
PUBLISHED_TWIN_TOLERANCE = 1e-4


def _state_columns(frame: pd.DataFrame, player: int) -> np.ndarray:
    return frame[[f"State{player}_{f}" for f in STATE_FIELDS]].to_numpy(np.float64)


def in_authors_order(features: pd.DataFrame, races: pd.DataFrame) -> pd.DataFrame:
    """Per-round rows in the order of the authors' table, which is their grid's (and
    racebound's grid's) order: scenarios as ``sim`` lists them (close_tail, far_tail,
    outside_edge, inside_edge), then the attacker's weights ascending (the last fastest),
    then the round; the race key breaks ties. Unlike the key (a hash that includes the
    model's fingerprint) this order stays when the model changes, so a seeded sample of
    rows reads the same rounds, and on the paper grid the rows line up with theirs."""
    order = {name: i for i, name in enumerate(sim.SCENARIOS)}
    sub = races.set_index("key")
    theta = sorted(c for c in races.columns if c.startswith("theta"))
    frame = features.reset_index(drop=True)
    keys = frame["key"].to_numpy()
    ranks = pd.DataFrame({
        "_scenario": sub["scenario"].astype(str).map(order).fillna(len(order)).loc[keys]
        .to_numpy(),
        **{f"_{c}": sub[c].to_numpy(np.float64)[sub.index.get_indexer(keys)] for c in theta},
        "_round": frame["round"].to_numpy(), "_key": keys})
    position = ranks.sort_values(list(ranks.columns), kind="stable").index.to_numpy()
    return frame.iloc[position].reset_index(drop=True)


def authors_round_table(features: pd.DataFrame, races: pd.DataFrame, *,
                        objectives: Sequence[str], experiment: int, states: str = "logged",
                        defender_weights: Sequence[float] = (1.0, 1.0, 1.0),
                        config: RaceConfig = sim.DEFAULT_CONFIG) -> RoundTable:
    """The authors' per-round table of these races from racebound's long features table,
    rows in the authors' order (:func:`in_authors_order`).

    Args:
        features: the run directory's features table (racebound's 1 = attacker, SI
            units, states at the round's start).
        races: their races-table rows (weights, planner).
        states: ``"logged"`` (one step into the round: the authors' table exactly) or
            ``"start"`` (the round's start).
        config: the race model the races ran under (a run directory's fingerprints tie
            it to the default).

    Raises:
        AnalysisError: no rows, a scenario without an authors' code, missing columns.
    """
    if states not in STATE_TIMES:
        raise AnalysisError(f"states {states!r}: one of {', '.join(STATE_TIMES)}")
    names, cars = authors_feature_names(objectives, experiment=experiment)
    if features.empty:
        raise AnalysisError("no per-round rows for this table")
    frame = in_authors_order(features, races)
    rows = len(frame)
    sub = races.set_index("key").loc[frame["key"]]
    theta = sub[[f"theta{i}" for i in (1, 2, 3)]].to_numpy(np.float64)
    n = 9

    def matrix(objective: str, player: int) -> np.ndarray:
        cols = [f"{objective}{player}_{i}_{j}" for i in range(1, n + 1)
                for j in range(1, n + 1)]
        missing = [c for c in cols if c not in frame.columns]
        if missing:
            raise AnalysisError(f"the features table has no column {missing[0]}")
        return frame[cols].to_numpy(np.float64)

    attacker_actions = frame["attacker_action"].to_numpy(np.int64)
    defender_actions = frame["defender_action"].to_numpy(np.int64)
    start_a, start_d = _state_columns(frame, 1), _state_columns(frame, 2)
    if states == "logged":
        state_a = first_step_states(start_a, attacker_actions, config.attacker_v_max, config)
        state_d = first_step_states(start_d, defender_actions, config.defender_v_max, config)
    else:
        state_a, state_d = start_a, start_d
    parts = [np.tile(np.asarray(defender_weights, dtype=np.float64), (rows, 1)), theta,
             defender_actions[:, None].astype(np.float64), np.full((rows, 1), float(n)),
             np.full((rows, 1), float(n))]
    # racebound's player 2 is the defender, the authors' player 1
    parts += [matrix(obj, 2) for obj in objectives]
    parts += [matrix(obj, 1) for obj in objectives]
    parts += [authors_state_units(state_d), authors_state_units(state_a)]
    if experiment == 2:
        scen = frame["scenario"].astype(str)
        unknown = sorted(set(scen) - set(AUTHORS_SCENARIO_CODES))
        if unknown:
            raise AnalysisError(f"the authors' table has no code for scenario {unknown[0]!r}")
        parts.append(scen.map(AUTHORS_SCENARIO_CODES.index).to_numpy(np.float64)[:, None])
        parts.append((frame["planner"].astype(str) == "vector").to_numpy(np.float64)[:, None])
    X = np.hstack(parts)
    assert X.shape[1] == len(names)
    return RoundTable(X, names, cars, attacker_actions, frame["key"].to_numpy(),
                      frame["round"].to_numpy(np.int64),
                      lowest_twin=lowest_twins(start_a, attacker_actions,
                                               config.attacker_v_max, config))


# ------------------------------------------------------------------ a published table

#: Columns that identify one race of a published table (with the planner flag).
_RACE_COLUMNS = ("Theta_a1", "Theta_b1", "Theta_c1", "Theta_a2", "Theta_b2", "Theta_c2",
                 SCENARIO_COLUMN, PLANNER_COLUMN)


@dataclass(frozen=True, eq=False)
class AuthorsTable:
    """A per-round table as the authors published it (one planner, both experiments'
    rows), checked and ready to be read by the pipelines.

    Attributes:
        frame: the table, columns in the authors' order (section 5), the target included.
        planner: ``"vector"`` or ``"scalar"`` (from the planner flag).
        source: where it was read from (shown in reports).
        digest: a hash of its contents (results computed from it are stored under it).
        race: per row, the index of its race (a run of consecutive rows with the same
            weights, scenario and planner flag), in file order.
        rounds: per row, its 1-based round within its race.
    """

    frame: pd.DataFrame
    planner: str
    source: str
    digest: str
    race: np.ndarray
    rounds: np.ndarray
    _starts: dict[RaceConfig, tuple[np.ndarray, np.ndarray] | str] = field(
        default_factory=dict, repr=False, compare=False)

    def start_states(self, config: RaceConfig = sim.DEFAULT_CONFIG
                     ) -> tuple[np.ndarray, np.ndarray]:
        """:func:`start_states_of_table`, computed once per race model.

        Raises:
            AnalysisError: as there.
        """
        if config not in self._starts:
            try:
                self._starts[config] = start_states_of_table(self, config)
            except AnalysisError as exc:
                self._starts[config] = str(exc)
        got = self._starts[config]
        if isinstance(got, str):
            raise AnalysisError(got)
        return got

    def rows(self, experiment: int) -> np.ndarray:
        """Positions of the rows of ``experiment`` (1: centerline spawns, 2: all)."""
        if experiment not in EXPERIMENT_CODES:
            raise AnalysisError(f"experiment {experiment}: the authors ran experiments 1 and 2")
        codes = self.frame[SCENARIO_COLUMN].to_numpy()
        return np.flatnonzero(np.isin(codes, EXPERIMENT_CODES[experiment]))

    def round_table(self, experiment: int, states: str = "logged",
                    config: RaceConfig = sim.DEFAULT_CONFIG) -> RoundTable:
        """The table the authors' pipeline reads for ``experiment``: the features in their
        order (experiment 1 without the scenario and the planner flag), the target
        ``action2``; ``states="start"`` puts the states at the round's start in place of
        the logged ones (:func:`start_states_of_table`).

        Raises:
            AnalysisError: ``start`` states cannot be derived (see there).
        """
        if states not in STATE_TIMES:
            raise AnalysisError(f"states {states!r}: one of {', '.join(STATE_TIMES)}")
        names, cars = authors_feature_names(("A", "B", "C"), experiment=experiment)
        rows = self.rows(experiment)
        if not len(rows):
            raise AnalysisError(f"{self.source} has no rows of experiment {experiment}")
        X = self.frame[list(names)].to_numpy(np.float64)[rows]
        y = self.frame[TARGET_COLUMN].to_numpy(np.int64)[rows]
        twins = None
        if states == "start":
            start_a, start_d = self.start_states(config)
            for player, values in ((1, start_d), (2, start_a)):
                first = names.index(f"State{player}_x")
                X[:, first:first + 5] = authors_state_units(values[rows])
        try:
            twins = lowest_twins(self.start_states(config)[0][rows], y,
                                 config.attacker_v_max, config, PUBLISHED_TWIN_TOLERANCE)
        except AnalysisError:
            pass  # twins need the start states; the reading that names them says why
        return RoundTable(X, names, cars, y,
                          np.char.mod("race-%d", self.race[rows]), self.rounds[rows],
                          lowest_twin=twins)


def start_states_of_table(table: AuthorsTable, config: RaceConfig = sim.DEFAULT_CONFIG
                          ) -> tuple[np.ndarray, np.ndarray]:
    """(attacker, defender) states at each row's round start (SI units, (rows, 5)): the
    scenario's spawn in round 1, else the previous row's logged states rolled on through
    the rest of their round (``steps_per_round - 1`` steps) with that row's actions.

    Raises:
        AnalysisError: a race's round-1 states are not one step from its scenario's spawn
            under ``config`` (the table was made with another race model).
    """
    frame = table.frame
    logged_d = si_state_units(frame[[f"State1_{f}" for f in AUTHORS_STATE_FIELDS]]
                              .to_numpy(np.float64))
    logged_a = si_state_units(frame[[f"State2_{f}" for f in AUTHORS_STATE_FIELDS]]
                              .to_numpy(np.float64))
    act_a = frame[TARGET_COLUMN].to_numpy(np.int64)
    act_d = frame["action1"].to_numpy(np.int64)
    start_a = np.empty_like(logged_a)
    start_d = np.empty_like(logged_d)
    first = table.rounds == 1
    later = np.flatnonzero(~first)  # a race's rows are consecutive (read_authors_table)
    steps = config.steps_per_round - 1
    start_a[later] = _advance(logged_a[later - 1], act_a[later - 1], config.attacker_v_max,
                              steps, config)
    start_d[later] = _advance(logged_d[later - 1], act_d[later - 1], config.defender_v_max,
                              steps, config)
    codes = frame[SCENARIO_COLUMN].to_numpy(np.int64)
    for row in np.flatnonzero(first):
        spawn_a, spawn_d = sim.get_scenario(AUTHORS_SCENARIO_CODES[codes[row]]
                                            ).initial_states(config)
        start_a[row], start_d[row] = spawn_a, spawn_d
    # round 1 checks the race model: one step from the spawn must give the logged row
    rows = np.flatnonzero(first)
    for start, logged, actions, v_max in ((start_a, logged_a, act_a, config.attacker_v_max),
                                          (start_d, logged_d, act_d, config.defender_v_max)):
        moved = authors_state_units(first_step_states(start[rows], actions[rows], v_max,
                                                      config))
        gap = np.abs(moved - authors_state_units(logged[rows])).max() if len(rows) else 0.0
        if not gap <= 1e-3:
            raise AnalysisError(
                f"{table.source}: round-1 states are {gap:.3g} (px, px/s or rad) from one "
                "step off their scenario's spawn: the table was not made with racebound's "
                "race model, so the states at the round's start cannot be derived")
    return start_a, start_d


def read_authors_table(path: str | os.PathLike[str]) -> AuthorsTable:
    """Read and check a per-round table the authors published (a Feather file, e.g.
    data/grid_search/vector/cost_stats_vec_cleaned.feather of their repository
    toazbenj/scenario_visualization).

    Raises:
        ImportFormatError: the file cannot be read, lacks a column of section 5, mixes
            planners, or holds a value the table cannot have (an action outside 0-8, a
            scenario code outside 0-3, a non-finite number).
    """
    source = str(path)
    try:
        frame = pd.read_feather(path)
    except FileNotFoundError:
        raise ImportFormatError(f"{source} does not exist") from None
    except (OSError, ValueError, ImportError) as exc:  # pyarrow's errors derive from these
        raise ImportFormatError(f"{source}: not a readable Feather table ({exc})") from None
    return authors_table_from_frame(frame, source)


def authors_table_from_frame(frame: pd.DataFrame, source: str = "the authors' table"
                             ) -> AuthorsTable:
    """:func:`read_authors_table` on a frame already in memory."""
    names, _ = authors_feature_names(("A", "B", "C"), experiment=2)
    wanted = (*names[:8], TARGET_COLUMN, *names[8:])
    missing = [c for c in wanted if c not in frame.columns]
    if missing:
        raise ImportFormatError(f"{source}: no column {missing[0]!r} (the authors' table has "
                            f"{len(wanted)} columns, docs/authors.md §5.3)")
    frame = frame[list(wanted)].reset_index(drop=True)
    if frame.empty:
        raise ImportFormatError(f"{source}: the table has no rows")
    numbers = frame.drop(columns=[PLANNER_COLUMN])
    try:
        values = numbers.to_numpy(np.float64)
    except (TypeError, ValueError):
        raise ImportFormatError(f"{source}: every column but the planner flag must be "
                            "numeric") from None
    if not np.isfinite(values).all():
        bad = numbers.columns[~np.isfinite(values).all(axis=0)][0]
        raise ImportFormatError(f"{source}: column {bad!r} holds a missing or infinite value")
    for column, allowed in ((TARGET_COLUMN, range(9)), ("action1", range(9)),
                            (SCENARIO_COLUMN, range(len(AUTHORS_SCENARIO_CODES)))):
        col = frame[column].to_numpy(np.float64)
        if not (np.isin(col, list(allowed))).all():
            bad = col[~np.isin(col, list(allowed))][0]
            raise ImportFormatError(f"{source}: column {column!r} holds {bad:g}; allowed "
                                f"{min(allowed)}-{max(allowed)}")
    flag = frame[PLANNER_COLUMN].astype(bool).to_numpy()
    if flag.any() != flag.all():
        raise ImportFormatError(f"{source}: rows of both planners ({PLANNER_COLUMN!r} is true "
                            "in some rows only); give one planner's table")
    keys = frame[list(_RACE_COLUMNS)].to_numpy(np.float64)
    new_race = np.ones(len(frame), dtype=bool)
    new_race[1:] = (keys[1:] != keys[:-1]).any(axis=1)
    race = np.cumsum(new_race) - 1
    starts = np.flatnonzero(new_race)
    rounds = np.arange(len(frame)) - starts[race] + 1
    digest = hashlib.blake2b(pd.util.hash_pandas_object(frame, index=False).to_numpy()
                             .tobytes(), digest_size=10).hexdigest()
    return AuthorsTable(frame, "vector" if flag.all() else "scalar", source, digest,
                        race.astype(np.int64), rounds.astype(np.int64))


def published_rows(keys: np.ndarray, rounds: np.ndarray, races: pd.DataFrame,
                   authors: AuthorsTable) -> np.ndarray:
    """For racebound's rounds (race ``keys`` and 1-based ``rounds``; ``races`` holds the
    races' rows), the position of the same race's same round in a published table,
    matched by the attacker's weights, the scenario and the round.

    Raises:
        AnalysisError: a race is of another planner than the published table's, a race
            appears twice in the table, or the table lacks one of these rounds.
    """
    frame = authors.frame
    theirs = pd.DataFrame({
        "t1": frame["Theta_a2"].round(9), "t2": frame["Theta_b2"].round(9),
        "t3": frame["Theta_c2"].round(9), "code": frame[SCENARIO_COLUMN].astype(np.int64),
        "round": authors.rounds, "position": np.arange(len(frame))})
    if theirs.duplicated(["t1", "t2", "t3", "code", "round"]).any():
        raise AnalysisError(f"{authors.source}: a race (weights and scenario) appears twice")
    sub = races.set_index("key").loc[np.asarray(keys)]
    other = sorted(set(sub["planner"].astype(str)) - {authors.planner})
    if other:
        raise AnalysisError(f"{authors.source} is the {authors.planner} planner's table, "
                            f"not the {other[0]} planner's")
    scen = sub["scenario"].astype(str)
    unknown = sorted(set(scen) - set(AUTHORS_SCENARIO_CODES))
    if unknown:
        raise AnalysisError(f"the authors' table has no code for scenario {unknown[0]!r}")
    ours = pd.DataFrame({
        "t1": sub["theta1"].to_numpy(np.float64).round(9),
        "t2": sub["theta2"].to_numpy(np.float64).round(9),
        "t3": sub["theta3"].to_numpy(np.float64).round(9),
        "code": scen.map(AUTHORS_SCENARIO_CODES.index).to_numpy(np.int64),
        "round": np.asarray(rounds, dtype=np.int64)})
    merged = ours.merge(theirs, how="left", on=["t1", "t2", "t3", "code", "round"])
    missing = int(merged["position"].isna().sum())
    if missing:
        raise AnalysisError(f"{authors.source} has no row for {missing:,} of these "
                            f"{len(ours):,} rounds (it holds other races than these)")
    return merged["position"].to_numpy(np.int64)


def authors_actions_for(keys: np.ndarray, rounds: np.ndarray, races: pd.DataFrame,
                        authors: AuthorsTable) -> np.ndarray:
    """The authors' own choice of the attacker's action in racebound's rounds (see
    :func:`published_rows`), e.g. to read their twin choices against racebound's.

    Raises:
        AnalysisError: as :func:`published_rows`.
    """
    positions = published_rows(keys, rounds, races, authors)
    return authors.frame[TARGET_COLUMN].to_numpy(np.int64)[positions]
