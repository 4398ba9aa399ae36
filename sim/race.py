"""The race: 30 decision rounds of a bimatrix game, outcomes and the result record."""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, NamedTuple, Sequence

import numpy as np
from numpy.typing import NDArray

from racebound.planners import (CostStructure, InvalidGameError, Planner, PlannerError, ScalarPlanner,
                      get_cost_structure, make_planner, min_pair_distances, round_objectives)
from racebound.planners.geometry import CHUNK

from .collision import rectangles_intersect
from .case import DEFAULT_CASE, RaceCase
from .config import DEFAULT_CONFIG, RaceConfig
from .dynamics import action_table, rollout
from .errors import ConfigError
from .features import FeatureRecord
from .rules import RuleSet, rule_set
from .scenarios import Scenario, get_scenario
from .track import KERNELS, angle_span_progress, point_angle, total_angles
from .outcome import METRICS, Outcome, metric_order

FloatArray = NDArray[np.float64]

@dataclass(frozen=True)
class RoundRecord:
    """One decision round: who chose what, from which states (x, y, v, phi, beta).

    ``attacker_ahead`` is the lead at the round's start under the rule set's accounting.
    ``counters`` are (passes, rounds with the attacker off the track, collision onsets)
    as they stand right after this round's decision and first integration step, the
    moment the authors' code updates them: passes under the rule set's accounting,
    off-track rounds among rounds 1..r-1, onsets (a step touching after one that did
    not) up to this round's first step.
    """

    attacker_action: int
    defender_action: int
    attacker_state: tuple[float, ...]
    defender_state: tuple[float, ...]
    attacker_ahead: bool
    adjusted: bool
    counters: tuple[int, int, int] = (0, 0, 0)


@dataclass(frozen=True)
class RaceResult:
    """The immutable record of a race; equal inputs give equal records.

    ``case`` is what ran, with every name resolved: the attacker planner's name, the
    solver it used, the rule set's name. ``decided`` lists the classifications that are
    final: all three after a full race; after an early stop, the ones whose value can no
    longer change.
    """

    case: RaceCase
    fingerprint: str
    outcome: Outcome
    rounds: tuple[RoundRecord, ...]
    steps_run: int
    stopped_early: bool
    decided: tuple[str, ...]
    features: FeatureRecord | None = field(default=None, compare=True)

    @property
    def classifications(self) -> dict[str, bool]:
        return self.outcome.classifications()

    def to_dict(self, features: bool = True) -> dict[str, Any]:
        case = self.case
        data: dict[str, Any] = {
            "scenario": case.scenario, "planner": case.planner, "solver": case.solver,
            "weights": list(case.weights), "cost_structure": case.cost_structure,
            "rules": case.rules, "metrics": list(case.metrics),
            "fingerprint": self.fingerprint,
            # a classification the race stopped before deciding is null, never a guess
            "classifications": {m: (c if m in self.decided else None)
                                for m, c in self.classifications.items()},
            "outcome": self.outcome.to_wire(),
            "rounds": [{**r.__dict__, "attacker_state": list(r.attacker_state),
                        "defender_state": list(r.defender_state),
                        "counters": list(r.counters)} for r in self.rounds],
            "steps_run": self.steps_run, "stopped_early": self.stopped_early,
            "decided": list(self.decided),
        }
        if features and self.features is not None:
            data["features"] = self.features.to_dict()
        return data

    def to_json(self, features: bool = True, indent: int | None = None) -> str:
        return json.dumps(self.to_dict(features), indent=indent, sort_keys=True)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "RaceResult":
        """A record of :meth:`to_dict`, also one written by older code (see
        :meth:`RaceCase.from_row`); its case records features when the record holds them."""
        rounds = tuple(RoundRecord(**{**r, "attacker_state": tuple(r["attacker_state"]),
                                       "defender_state": tuple(r["defender_state"]),
                                       "counters": tuple(r.get("counters", (0, 0, 0)))})
                       for r in data["rounds"])
        feats = data.get("features")
        case = RaceCase.from_row(data).with_(features=bool(feats))
        return cls(case, data["fingerprint"], Outcome.from_wire(data["outcome"]), rounds,
                   data["steps_run"], data["stopped_early"], tuple(data["decided"]),
                   FeatureRecord.from_dict(feats) if feats else None)


def _check_metrics(metrics: Iterable[str]) -> frozenset[str]:
    try:
        return frozenset(metric_order(metrics))
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def _resolve_planner(planner: str | Planner, weights: Sequence[float] | None,
                     solver: str | None, g: int, rules: RuleSet) -> tuple[Planner, str | None]:
    if isinstance(planner, str):
        if weights is None:
            raise ConfigError("weights are required when the planner is given by name")
        options = rules.planner_options(planner)
        if solver:
            options["solver"] = solver
        try:
            built = make_planner(planner, weights, **options)
        except PlannerError as exc:
            raise ConfigError(str(exc)) from exc
    else:
        built = planner
    if len(built.weights) != g:
        raise ConfigError(f"{len(built.weights)} weights given for {g} objectives")
    return built, getattr(built, "solver", None)


def run_case(case: RaceCase, *, config: RaceConfig = DEFAULT_CONFIG,
             profile: dict[str, float] | None = None) -> RaceResult:
    """Run the race ``case`` describes (see :func:`run_race`, which takes the same inputs
    one by one, or as objects)."""
    return run_race(case.scenario, case.planner, case.weights, case.cost_structure,
                    solver=case.solver, rules=case.rules, config=config,
                    stop_when_decided=case.metrics, features=case.features, profile=profile)


def run_race(scenario: str | Scenario = DEFAULT_CASE.scenario,
             planner: str | Planner = DEFAULT_CASE.planner,
             weights: Sequence[float] | None = DEFAULT_CASE.weights,
             cost_structure: str | CostStructure = DEFAULT_CASE.cost_structure, *,
             solver: str | None = DEFAULT_CASE.solver,
             rules: str | RuleSet = DEFAULT_CASE.rules, config: RaceConfig = DEFAULT_CONFIG,
             stop_when_decided: Iterable[str] = DEFAULT_CASE.metrics,
             features: bool = DEFAULT_CASE.features,
             profile: dict[str, float] | None = None) -> RaceResult:
    """Run one race headlessly and deterministically; the defaults are
    :data:`racebound.sim.case.DEFAULT_CASE`'s.

    Args:
        scenario: spawn scenario name (see ``sim.SCENARIOS``) or a Scenario.
        planner: attacker planner name (``"scalar"``, ``"vector"``) or a Planner object
            (then ``weights`` and ``solver`` are taken from it, and the rule set's planner
            options do not apply to it).
        weights: attacker objective weights theta, one per objective, finite and >= 0.
        cost_structure: ``"radial"``, ``"linear"`` or a CostStructure.
        solver: vector planner solver (``"fast"`` default, ``"cvxpy"`` reference).
        rules: rule set name (``sim.RULE_SETS``: ``"authors"`` or
            ``"corrected"``) or a RuleSet: cost numerics, vector method, accounting.
        config: the race model constants.
        stop_when_decided: classifications (subset of ``METRICS``); the race stops at the
            end of the first round after which all of them are final.
        features: record the per-round features (costs of both players, states, actions).
        profile: if given, receives seconds spent per stage (roll-outs, costs, decisions,
            outcomes), accumulated. With a built-in cost structure one kernel call rolls
            out both cars and builds both cost tensors: its time is under "rollouts", and
            "costs" stays 0.

    Raises:
        ConfigError: unknown scenario, planner, solver, metric, rule set or cost
            structure, or weights of the wrong number or value.
    """
    scen = get_scenario(scenario)
    rs = rule_set(rules)
    try:
        structure = get_cost_structure(cost_structure)
    except PlannerError as exc:
        raise ConfigError(str(exc)) from exc
    g = structure.g
    attacker, solver_used = _resolve_planner(planner, weights, solver, g, rs)
    try:
        defender = ScalarPlanner(config.defender_weights or (1.0,) * g)
    except InvalidGameError as exc:
        raise ConfigError(f"defender weights: {exc}") from exc
    if len(defender.weights) != g:
        raise ConfigError(f"defender has {len(defender.weights)} weights for {g} objectives")
    wanted = _check_metrics(stop_when_decided)
    numerics = rs.costs
    rounding = tuple((structure.objectives.index(name), decimals)
                     for name, decimals in numerics.objective_decimals
                     if name in structure.objectives)
    at_decisions = rs.accounting == "decision_points"

    accel, steer = action_table(config)
    steps, dt, veh, params = config.steps_per_round, config.dt, config.vehicle, config.costs
    state_a, state_d = scen.initial_states(config)
    laps_a = laps_d = 0
    angle_a, angle_d = point_angle(*state_a[:2].tolist()), point_angle(*state_d[:2].tolist())
    if angle_a >= angle_d:
        raise ConfigError(f"scenario {scen.name!r}: the attacker must start behind the defender")

    timer = time.perf_counter
    rollout_s = costs_s = decisions_s = outcomes_s = 0.0  # seconds per stage
    records: list[RoundRecord] = []
    feat_a: list[np.ndarray] = []
    feat_d: list[np.ndarray] = []
    feat_states: list[np.ndarray] = []
    feat_actions: list[tuple[int, int]] = []
    passed = out_of_bounds = collided = False
    dx, dy = (state_a[:2] - state_d[:2]).tolist()
    start_gap = math.sqrt(dx * dx + dy * dy)  # as the kernels measure a gap
    min_distance = float(start_gap)
    diag = 2.0 * veh.half_diagonal
    if start_gap <= diag:
        collided = bool(rectangles_intersect(state_a[None, :2], state_a[None, 3],
                                             state_d[None, :2], state_d[None, 3],
                                             veh.length, veh.width)[0])
    touching = collided
    passes, off_rounds, onsets = 0, 0, int(collided)
    was_ahead = True  # the authors' "previous" lead before round 1 counts as ahead
    ahead_step = False  # the attacker starts behind (checked above)
    realised = [0.0] * g  # Python floats: the same double additions as a float64 array
    adjustments = lead_rounds = steps_run = 0
    total_a, total_d = angle_a, angle_d
    r_in, r_out = params.r_inner, params.r_outer
    lap_from, lap_to = config.lap_from, config.lap_to
    length, width = veh.length, veh.width
    execute_kernel = KERNELS.impl.execute

    # The built-in cost structures are evaluated by the round kernel (race_round,
    # sim/_kernels.c): both roll-outs, the rounding, progress, distances and both cost
    # tensors in one call, with the planners' own C (planners/_costs.h). Another
    # structure runs the same steps one numpy call at a time; both give the same doubles.
    fused = structure.kernel is not None
    if fused:
        round_kernel = KERNELS.impl.race_round
        c1, c2, c3, c4, squared = structure.kernel_constants(params)
        pairs = np.asarray(rounding, dtype=np.int64).reshape(-1, 2)
        k = accel.shape[0]
        round_points = numerics.point_decimals is not None
        point_decimals = numerics.point_decimals if numerics.point_decimals is not None else 0
        span = numerics.progress == "angle_span"
        v_max_a, v_max_d, l_r, l_f = config.attacker_v_max, config.defender_v_max, veh.l_r, veh.l_f
        cutoff = params.proximity_range

    for index in range(config.rounds):
        t0 = timer()
        last_round = index == config.rounds - 1
        if fused:
            points = np.empty((2, k, steps, 2))
            headings = np.empty((2, k, steps))
            finals = np.empty((2, k, 5))
            costs = np.empty((2, 3, k, k))
            angle_a, angle_d, bad = round_kernel(
                state_a, state_d, accel, steer, v_max_a, v_max_d, dt, l_r, l_f, angle_a, laps_a,
                angle_d, laps_d, at_decisions, lap_from, lap_to, point_decimals, round_points,
                span, structure.kernel, c1, c2, c3, c4, squared, cutoff, CHUNK, pairs, points,
                headings, finals, costs)
            if bad is not None:  # as CostStructure.evaluate_both refuses them
                raise InvalidGameError(f"{bad} contains non-finite values")
            t1 = t2 = timer()
        else:
            if at_decisions:  # the authors measure angles from the unrounded state
                angle_a = point_angle(*state_a[:2].tolist())
                angle_d = point_angle(*state_d[:2].tolist())
            roll_a = rollout(state_a, accel, steer, config.attacker_v_max, steps, dt, veh)
            roll_d = rollout(state_d, accel, steer, config.defender_v_max, steps, dt, veh)
            dist = None
            if numerics.point_decimals is None:
                pts_a, pts_d = roll_a.points, roll_d.points
            else:
                pts_a = np.round(roll_a.points, numerics.point_decimals)
                pts_d = np.round(roll_d.points, numerics.point_decimals)
                dist = min_pair_distances(pts_a, pts_d, params.proximity_range)
            if numerics.progress == "angle_span":
                end_a = angle_span_progress(pts_a, angle_a, laps_a)
                end_d = angle_span_progress(pts_d, angle_d, laps_d)
            else:
                end_a = total_angles(pts_a, angle_a, laps_a, lap_from, lap_to, False)[0][:, 0]
                end_d = total_angles(pts_d, angle_d, laps_d, lap_from, lap_to, False)[0][:, 0]
            t1 = timer()
            both = structure.evaluate_both(roll_a.points, roll_d.points, end_a, end_d, params,
                                           dist)
            costs = np.stack(both)
            if rounding:
                round_objectives(costs[0], rounding)
                round_objectives(costs[1], rounding)
            points = np.stack([roll_a.points, roll_d.points])
            headings = np.stack([roll_a.headings, roll_d.headings])
            finals = np.stack([roll_a.final, roll_d.final])
            t2 = timer()
        costs_a, costs_d = costs[0], costs[1]
        dec_d = defender.decide(costs_d, None)
        dec_a = attacker.decide(costs_a, dec_d.composite.T)
        ka, kd = dec_a.action, dec_d.action
        t3 = timer()

        start_angle_a, start_laps_a = angle_a, laps_a
        lead_now = total_a > total_d
        done = ExecutedRound._make(execute_kernel(  # execute(), without its frame
            points[0, ka], headings[0, ka], points[1, kd], headings[1, kd], angle_a, laps_a,
            angle_d, laps_d, ahead_step, touching, lap_from, lap_to, r_in, r_out, length, width))
        ahead_step, touching = done.ahead_last, done.touching_last
        total_a, laps_a, angle_a = done.total_a, done.laps_a, done.angle_a
        total_d, laps_d, angle_d = done.total_d, done.laps_d, done.angle_d
        counted = not (at_decisions and last_round)  # the authors never count round R
        if at_decisions:
            lead_now = ((start_angle_a > done.first_angle_d
                         and start_laps_a >= done.first_laps_d)
                        or start_laps_a > done.first_laps_d)
            passes += lead_now and not was_ahead
            was_ahead = lead_now
            passed = passes > 0
            round_passes = passes
        else:
            round_passes = passes + done.first_step_changed
            passes += done.changes
            passed = passed or done.ahead_any
        counters = (int(round_passes), off_rounds, onsets + int(done.first_step_onset))
        onsets += done.onsets
        if counted:
            off_rounds += done.off_track
            out_of_bounds = out_of_bounds or done.off_track
            realised = [r + c for r, c in zip(realised, costs_a[:, ka, kd].tolist())]
        collided = collided or done.touched
        lead_rounds += lead_now
        min_distance = min(min_distance, done.min_gap)
        adjustments += dec_a.adjusted
        records.append(RoundRecord(ka, kd, tuple(state_a.tolist()), tuple(state_d.tolist()),
                                   bool(lead_now), bool(dec_a.adjusted), counters))
        if features:
            feat_a.append(costs_a)
            feat_d.append(costs_d)
            feat_states.append(np.stack([state_a, state_d]))
            feat_actions.append((ka, kd))
        state_a, state_d = finals[0, ka], finals[1, kd]
        steps_run += steps
        t4 = timer()
        rollout_s += t1 - t0
        costs_s += t2 - t1
        decisions_s += t3 - t2
        outcomes_s += t4 - t3
        if wanted and wanted <= _decided(passed, out_of_bounds, collided, False):
            break

    full = len(records) == config.rounds
    decided = _decided(passed, out_of_bounds, collided, full)
    if profile is not None:
        stages = {"rollouts": rollout_s, "costs": costs_s, "decisions": decisions_s,
                  "outcomes": outcomes_s}
        for key, value in stages.items():
            profile[key] = profile.get(key, 0.0) + value
    outcome = Outcome(bool(passed), bool(out_of_bounds), bool(collided), float(min_distance),
                      lead_rounds / len(records), tuple(float(c) for c in realised),
                      int(adjustments))
    feats = None
    if features:
        feats = FeatureRecord(structure.objectives, np.stack(feat_a), np.stack(feat_d),
                              np.stack(feat_states), np.asarray(feat_actions, dtype=np.int64))
    try:
        case = RaceCase(scen.name, attacker.name, tuple(float(w) for w in attacker.weights),
                        structure.name, solver_used, rs.name, tuple(wanted), bool(features))
    except ConfigError as exc:  # a Planner object with weights a case refuses
        raise ConfigError(f"the race's inputs: {exc}") from None
    return RaceResult(case, config.fingerprint(rs), outcome, tuple(records), steps_run,
                      not full, metric_order(decided), feats)


class ExecutedRound(NamedTuple):
    """What the executed round did, step by step (the ``execute`` kernel's fields, in order).

    "Ahead" compares the cars' total angles (polar angle + 2 pi per lap, rad); the
    attacker is off the track where its distance from the centre is below ``r_in`` or
    above ``r_out``; touching is footprints overlapping or touching.
    """

    ahead_any: bool
    """The attacker was ahead at some step."""
    off_track: bool
    """The attacker was off the track at some step."""
    min_gap: float
    """Smallest distance between the cars' centres over the steps (m)."""
    touched: bool
    """The footprints touched at some step."""
    changes: int
    """Behind-to-ahead changes (the state before the first step: ``ahead_before``)."""
    first_step_changed: bool
    """The first step was such a change."""
    ahead_last: bool
    """The attacker was ahead at the last step."""
    onsets: int
    """Collision onsets: a touching step after one that was not (before the first step:
    ``touching_before``)."""
    first_step_onset: bool
    """The first step was an onset."""
    touching_last: bool
    """The footprints touched at the last step."""
    total_a: float
    """The attacker's total angle at the last step (rad)."""
    laps_a: int
    """The attacker's laps at the last step."""
    angle_a: float
    """The attacker's polar angle at the last step (rad, [0, 2 pi))."""
    total_d: float
    """The defender's total angle at the last step (rad)."""
    laps_d: int
    """The defender's laps at the last step."""
    angle_d: float
    """The defender's polar angle at the last step (rad)."""
    first_angle_d: float
    """The defender's polar angle after the first step (rad)."""
    first_laps_d: int
    """The defender's laps after the first step."""


def execute(path_a: FloatArray, head_a: FloatArray, path_d: FloatArray, head_d: FloatArray,
            angle_a: float, laps_a: int, angle_d: float, laps_d: int, ahead_before: bool,
            touching_before: bool, lap_from: float, lap_to: float, r_in: float, r_out: float,
            length: float, width: float) -> ExecutedRound:
    """Outcomes of the executed round: the attacker's path (T, 2) (m) and headings (T,)
    (rad), the defender's, both cars' polar angles (rad) and laps before the round, the
    lead and touching before it, the lap rule (rad), the track's radii (m) and the
    footprint (m). The ``execute`` kernel (``sim/_kernels.c``) walks the T steps once."""
    return ExecutedRound(*KERNELS.impl.execute(
        path_a, head_a, path_d, head_d, angle_a, laps_a, angle_d, laps_d, ahead_before,
        touching_before, lap_from, lap_to, r_in, r_out, length, width))


def _decided(passed: bool, out_of_bounds: bool, collided: bool, finished: bool) -> frozenset[str]:
    """Classifications whose value can no longer change."""
    if finished:
        return frozenset(METRICS)
    done = set()
    if passed:
        done.add("pass")
    if out_of_bounds:
        done.add("bounds")
    if collided:
        done.add("collision")
    return frozenset(done)


__all__ = ["ExecutedRound", "RaceResult", "RoundRecord", "execute", "run_case", "run_race"]
