"""The one race replay of the report and the viewer: re-run a race (races are
deterministic) from a logged sample or an exploration's point, trace both cars step by
step, find where the attacker passed, left the track or collided, and compare two races
feature by feature."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

import sim

from analysis.errors import OutOfDomainError
from analysis.present.exploration import ExplorationView
from analysis.present.plotly import FAILURE, SUCCESS
from sim.case import recorded_rules


@dataclass(frozen=True)
class RoundInfo:
    number: int
    attacker_action: int
    defender_action: int
    attacker_ahead: bool
    adjusted: bool
    actions: Sequence[str]

    def hover(self, who: str) -> str:
        mine = self.attacker_action if who == "attacker" else self.defender_action
        return (f"round {self.number}: {who} action {mine + 1} ({self.actions[mine]})"
                + ("<br>attacker ahead" if self.attacker_ahead else ""))


@dataclass(frozen=True)
class Event:
    label: str
    round: int
    x: float
    y: float
    colour: str
    symbol: str


@dataclass(frozen=True)
class RaceTrace:
    """Both cars' positions (m) at every simulated step, index of each round's start."""

    result: sim.RaceResult
    attacker: np.ndarray
    defender: np.ndarray
    round_starts: list[int]
    rounds: list[RoundInfo]
    events: list[Event]
    r_inner: float
    r_outer: float


def action_labels(config: sim.RaceConfig = sim.DEFAULT_CONFIG) -> list[str]:
    """Action k (0-based) in words: 'speed up, left' etc. (sim.dynamics.action_table)."""
    speeds = ("slow down", "hold speed", "speed up")
    turns = ("right", "straight", "left")
    return [f"{speeds[k // 3]}, {turns[k % 3]}" for k in range(9)]


def run_logged_race(row: dict[str, Any], rules: str | None) -> sim.RaceResult:
    """The race of a logged sample (a store row), run in full (not stopped early) with
    features, under ``rules`` (None: the row's own, read as ``RaceCase.from_row`` does)."""
    case = sim.RaceCase.from_row({**row, "rules": rules or row.get("rules")})
    return sim.run_case(case.with_(metrics=(), features=True))


def rolled_out(result: sim.RaceResult, config: sim.RaceConfig = sim.DEFAULT_CONFIG
               ) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """Every simulated step of both cars (attacker, defender), each as positions (m,
    shape (steps, 2)) and headings (rad): each round's executed action rolled out from
    the recorded round-start state, exactly as the race did; a round is its start and
    ``config.steps_per_round`` steps."""
    from sim.dynamics import action_table, rollout

    accel, steer = action_table(config)
    pos: list[list[np.ndarray]] = [[], []]
    head: list[list[np.ndarray]] = [[], []]
    for rnd in result.rounds:
        for who, (state, action, vmax) in enumerate((
                (rnd.attacker_state, rnd.attacker_action, config.attacker_v_max),
                (rnd.defender_state, rnd.defender_action, config.defender_v_max))):
            st = np.asarray(state, dtype=float)
            roll = rollout(st, accel, steer, vmax, config.steps_per_round, config.dt,
                           config.vehicle)
            pos[who].append(np.vstack([st[None, :2], roll.points[action]]))
            head[who].append(np.concatenate([[st[3]], roll.headings[action]]))
    return ((np.vstack(pos[0]), np.concatenate(head[0])),
            (np.vstack(pos[1]), np.concatenate(head[1])))


def executed_paths(result: sim.RaceResult, config: sim.RaceConfig = sim.DEFAULT_CONFIG
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Every simulated position (m) of both cars (see :func:`rolled_out`)."""
    (attacker, _), (defender, _) = rolled_out(result, config)
    return attacker, defender


def trace_race(result: sim.RaceResult, config: sim.RaceConfig = sim.DEFAULT_CONFIG
               ) -> RaceTrace:
    from sim.collision import footprints_touch
    from sim.track import polar_angle, reference_total_angles

    labels = action_labels(config)
    starts = [i * (config.steps_per_round + 1) for i in range(len(result.rounds))]
    rounds = [RoundInfo(number, rnd.attacker_action, rnd.defender_action,
                        rnd.attacker_ahead, rnd.adjusted, labels)
              for number, rnd in enumerate(result.rounds, start=1)]
    (att, ha), (dfd, hd) = rolled_out(result, config)
    params = config.costs
    r_in, r_out = params.r_inner, params.r_outer
    step_round = np.repeat(np.arange(1, len(starts) + 1), config.steps_per_round + 1)
    events: list[Event] = []
    out = result.outcome
    if out.passed:
        tot_a = reference_total_angles(att, float(polar_angle(att[0])), 0, config.lap_from,
                                       config.lap_to)
        tot_d = reference_total_angles(dfd, float(polar_angle(dfd[0])), 0, config.lap_from,
                                       config.lap_to)
        ahead = np.flatnonzero(tot_a > tot_d)
        if len(ahead):
            i = int(ahead[0])
            events.append(Event("passed", int(step_round[i]), float(att[i, 0]),
                                float(att[i, 1]), SUCCESS, "star"))
    if out.out_of_bounds:
        r = np.hypot(att[:, 0], att[:, 1])
        off = np.flatnonzero((r < r_in) | (r > r_out))
        if len(off):
            i = int(off[0])
            events.append(Event("left the track", int(step_round[i]), float(att[i, 0]),
                                float(att[i, 1]), FAILURE, "x"))
    if out.collision:
        reach = float(np.hypot(config.vehicle.length, config.vehicle.width))
        near = np.flatnonzero(np.hypot(*(att - dfd).T) <= reach)
        for k in near:
            i = int(k)
            if footprints_touch(float(att[i, 0]), float(att[i, 1]), float(ha[i]),
                                float(dfd[i, 0]), float(dfd[i, 1]), float(hd[i]),
                                config.vehicle.length, config.vehicle.width):
                events.append(Event("collision", int(step_round[i]),
                                    float((att[i, 0] + dfd[i, 0]) / 2),
                                    float((att[i, 1] + dfd[i, 1]) / 2), "#000000",
                                    "star-diamond"))
                break
    return RaceTrace(result, att, dfd, starts, rounds, events, r_in, r_out)


@dataclass(frozen=True)
class FeatureDifference:
    name: str
    this: float
    other: float
    score: float
    """|this - other| divided by the spread of the feature's family (same objective and
    player, or same state field) over both races: comparable across units."""


def _family(name: str) -> str:
    head = name.split("_", 1)[0]
    if head.startswith("State"):
        return name.rsplit("_", 1)[0]  # State1_v, State2_phi, ...
    return head  # Prog1, Bound2, ...


def feature_differences(a: sim.FeatureRecord, b: sim.FeatureRecord, top: int = 12
                        ) -> list[FeatureDifference]:
    """The ``top`` features that differ most between two races (rounds both ran)."""
    da, db = a.as_dict(), b.as_dict()
    names = [n for n in da if n in db]
    va = np.array([da[n] for n in names])
    vb = np.array([db[n] for n in names])
    families = [_family(n) for n in names]
    spread: dict[str, float] = {}
    for fam in set(families):
        idx = [i for i, f in enumerate(families) if f == fam]
        vals = np.concatenate([va[idx], vb[idx]])
        spread[fam] = float(np.std(vals)) or 1.0
    score = np.abs(va - vb) / np.array([spread[f] for f in families])
    out: list[FeatureDifference] = []
    seen: set[tuple[str, str, float, float]] = set()
    for i in np.argsort(-score, kind="stable"):
        if score[i] <= 0 or len(out) == top:
            break
        # Entries of one matrix often move together: list one per family, round and values.
        tie = (families[i], names[i].rsplit("_", 1)[-1], round(float(va[i]), 6),
               round(float(vb[i]), 6))
        if tie in seen:
            continue
        seen.add(tie)
        out.append(FeatureDifference(names[i], float(va[i]), float(vb[i]), float(score[i])))
    return out


def first_divergence(a: sim.RaceResult, b: sim.RaceResult) -> dict[str, Any] | None:
    """The first round whose chosen actions differ between two races."""
    labels = action_labels()
    for ra, rb in zip(a.rounds, b.rounds):
        if (ra.attacker_action, ra.defender_action) != (rb.attacker_action, rb.defender_action):
            number = a.rounds.index(ra) + 1
            return {"round": number,
                    "this": f"attacker {labels[ra.attacker_action]}, defender "
                            f"{labels[ra.defender_action]}",
                    "other": f"attacker {labels[rb.attacker_action]}, defender "
                             f"{labels[rb.defender_action]}"}
    return None


@dataclass(frozen=True)
class Replay:
    """One re-simulated race: its weights, outcome and both cars' executed paths."""

    weights: tuple[float, ...]
    result: sim.RaceResult
    attacker_path: np.ndarray
    defender_path: np.ndarray

    def classification(self, metric: str) -> bool:
        return bool(self.result.classifications[metric])


def replay(view: ExplorationView, point: np.ndarray) -> Replay:
    """Re-simulate the race at normalised ``point`` of a replayable view."""
    if not view.replayable:
        raise OutOfDomainError(f"{view.name}: scenario/planner/metric unknown; cannot replay")
    weights = tuple(float(w) for w in view.domain.to_weights(np.asarray(point)))
    result = sim.run_race(view.scenario, view.planner, weights,  # type: ignore[arg-type]
                          rules=recorded_rules(view.rules))
    a, d = executed_paths(result)
    return Replay(weights, result, a, d)
