"""Plotly figure specifications as plain JSON-ready dicts (no I/O, no plotly import).

The live viewer sends them to the page, which draws them with ``Plotly.react``; the static
report embeds the same dicts with plotly's JavaScript inlined. Sample traces carry the
sample id as ``customdata`` so a click on a point can ask for its replay.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

SUCCESS, FAILURE, BOUNDARY, NORMAL = "#2ca02c", "#d62728", "#1f5fbf", "#0b2e6b"
ATTACKER, DEFENDER = "#ff7f0e", "#7b3fa0"
#: The weight axes: what each objective's weight is (both cost structures' objectives are
#: progress, bounds and proximity, in that order).
AXES = ("θ1 progress", "θ2 bounds", "θ3 proximity")
PAIRS = ((0, 1), (0, 2), (1, 2))


@dataclass(frozen=True)
class PointSet:
    """Samples to draw (weight units), their class, phase and id (None: not clickable)."""

    points: np.ndarray
    classes: np.ndarray
    phases: Sequence[str]
    ids: Sequence[str | None]


@dataclass(frozen=True)
class BoundarySet:
    """Boundary points (weight units) and unit surface normals (success -> failure)."""

    points: np.ndarray
    normals: np.ndarray
    estimated: bool


def _axis_names(dims: int) -> tuple[str, ...]:
    return AXES if dims == 3 else tuple(f"θ{i + 1}" for i in range(dims))


def _hover(names: Sequence[str], extra: str = "%{text}") -> str:
    coords = "<br>".join(f"{n} %{{{c}:.4f}}" for n, c in zip(names, "xyz"))
    return f"{coords}<br>{extra}<extra>%{{fullData.name}}</extra>"


def weight_space_3d(samples: PointSet, boundary: BoundarySet | None, *, title: str = "",
                    normal_length: float = 0.08, uirevision: str = "keep") -> dict[str, Any]:
    """Rotatable 3D scatter of the weight space: successes, failures, boundary points and
    their surface normals (cones pointing from success toward failure)."""
    names = _axis_names(samples.points.shape[1] if samples.points.ndim == 2 else 3)
    data: list[dict[str, Any]] = []
    for mask_value, colour, label in ((True, SUCCESS, "success"), (False, FAILURE, "failure")):
        mask = samples.classes == mask_value
        pts = samples.points[mask]
        ids = [samples.ids[int(i)] for i in np.flatnonzero(mask)]
        phases = [samples.phases[int(i)] for i in np.flatnonzero(mask)]
        data.append({
            "type": "scatter3d", "mode": "markers", "name": f"{label} ({len(pts)})",
            "x": _col(pts, 0), "y": _col(pts, 1), "z": _col(pts, 2), "customdata": ids,
            "text": phases, "hovertemplate": _hover(names, "phase %{text}" + (
                "<br>%{customdata}" if any(ids) else "")),
            "marker": {"size": 3, "color": colour, "opacity": 0.8}})
    if boundary is not None and len(boundary.points):
        b, n = boundary.points, boundary.normals
        data.append({
            "type": "scatter3d", "mode": "markers",
            "name": f"boundary points ({len(b)})" + (", estimated" if boundary.estimated else ""),
            "x": _col(b, 0), "y": _col(b, 1), "z": _col(b, 2),
            "text": ["boundary point"] * len(b), "hovertemplate": _hover(names),
            "marker": {"size": 3.5, "color": BOUNDARY, "symbol": "diamond"}})
        if len(n) == len(b):
            tips = b + n * normal_length
            seg = np.full((3 * len(b), 3), np.nan)
            seg[0::3], seg[1::3] = b, tips
            data.append({
                "type": "scatter3d", "mode": "lines", "name": "surface normals",
                "legendgroup": "normals", "x": _col(seg, 0), "y": _col(seg, 1),
                "z": _col(seg, 2), "hoverinfo": "skip", "connectgaps": False,
                "line": {"color": NORMAL, "width": 3}})
            # Small arrowheads at the tips: the normals point from success to failure.
            data.append({
                "type": "cone", "name": "surface normals", "legendgroup": "normals",
                "showlegend": False, "x": _col(tips, 0), "y": _col(tips, 1),
                "z": _col(tips, 2), "u": _col(n, 0), "v": _col(n, 1), "w": _col(n, 2),
                "anchor": "tip", "sizemode": "absolute", "sizeref": normal_length * 0.35,
                "showscale": False, "hoverinfo": "skip",
                "colorscale": [[0, NORMAL], [1, NORMAL]]})
    axis = {"range": [0, 1], "backgroundcolor": "#f6f6f6"}
    layout = {
        "title": {"text": title, "font": {"size": 14}, "x": 0.01, "xanchor": "left"}, "uirevision": uirevision,
        "margin": {"l": 0, "r": 0, "t": 30 if title else 0, "b": 0},
        "legend": {"x": 0, "y": 1, "bgcolor": "rgba(255,255,255,0.7)"},
        "scene": {"xaxis": {**axis, "title": {"text": names[0]}},
                  "yaxis": {**axis, "title": {"text": names[1]}},
                  "zaxis": {**axis, "title": {"text": names[2]}},
                  "aspectmode": "cube", "camera": {"eye": {"x": 1.6, "y": -1.6, "z": 1.0}}}}
    return {"data": data, "layout": layout}


def projections_2d(samples: PointSet, boundary: BoundarySet | None, *, title: str = "",
                   uirevision: str = "keep") -> dict[str, Any]:
    """The three 2D projections (θ1-θ2, θ1-θ3, θ2-θ3) side by side."""
    dims = samples.points.shape[1] if samples.points.ndim == 2 else 3
    names = _axis_names(dims)
    data: list[dict[str, Any]] = []
    layout: dict[str, Any] = {"title": {"text": title, "font": {"size": 14}, "x": 0.01, "xanchor": "left"},
                              "uirevision": uirevision, "margin": {"l": 50, "r": 10, "t": 40,
                                                                  "b": 45},
                              "legend": {"orientation": "h", "y": -0.25}, "hovermode": "closest"}
    pairs = [p for p in PAIRS if max(p) < dims]
    width = 1.0 / len(pairs)
    for k, (i, j) in enumerate(pairs, start=1):
        suffix = "" if k == 1 else str(k)
        for value, colour, label in ((True, SUCCESS, "success"), (False, FAILURE, "failure")):
            mask = samples.classes == value
            pts = samples.points[mask]
            ids = [samples.ids[int(q)] for q in np.flatnonzero(mask)]
            data.append({"type": "scattergl", "mode": "markers", "name": label,
                         "legendgroup": label, "showlegend": k == 1,
                         "x": _col(pts, i), "y": _col(pts, j), "customdata": ids,
                         "xaxis": f"x{suffix}", "yaxis": f"y{suffix}",
                         "hovertemplate": f"{names[i]} %{{x:.4f}}<br>{names[j]} %{{y:.4f}}"
                                          "<extra>%{fullData.name}</extra>",
                         "marker": {"size": 4, "color": colour, "opacity": 0.6}})
        if boundary is not None and len(boundary.points):
            b = boundary.points
            data.append({"type": "scattergl", "mode": "markers", "name": "boundary points",
                         "legendgroup": "boundary", "showlegend": k == 1,
                         "x": _col(b, i), "y": _col(b, j), "xaxis": f"x{suffix}",
                         "yaxis": f"y{suffix}", "hoverinfo": "skip",
                         "marker": {"size": 5, "color": BOUNDARY, "symbol": "diamond"}})
        lo, hi = (k - 1) * width + 0.04, k * width - 0.02
        layout[f"xaxis{suffix}"] = {"domain": [lo, hi], "range": [0, 1],
                                    "title": {"text": names[i]}, "anchor": f"y{suffix}"}
        layout[f"yaxis{suffix}"] = {"range": [0, 1], "title": {"text": names[j]},
                                    "anchor": f"x{suffix}", "scaleanchor": f"x{suffix}"}
    return {"data": data, "layout": layout}


def phase_counts(counts: dict[str, tuple[int, int]], title: str = "samples by phase"
                 ) -> dict[str, Any]:
    """Stacked bars: per phase, successes and failures."""
    phases = list(counts)
    return {"data": [
        {"type": "bar", "name": "success", "x": phases, "y": [counts[p][0] for p in phases],
         "marker": {"color": SUCCESS}},
        {"type": "bar", "name": "failure", "x": phases, "y": [counts[p][1] for p in phases],
         "marker": {"color": FAILURE}}],
        "layout": {"barmode": "stack", "title": {"text": title, "font": {"size": 14}, "x": 0.01, "xanchor": "left"},
                   "margin": {"l": 50, "r": 10, "t": 40, "b": 40}, "uirevision": "keep",
                   "legend": {"orientation": "h", "y": -0.2}}}


def running_volume(series: Mapping[str, tuple[Sequence[int], Sequence[float]]],
                   stated: float | None) -> dict[str, Any]:
    """Volume estimates against the number of samples taken so far."""
    data: list[dict[str, Any]] = [
        {"type": "scatter", "mode": "lines+markers", "name": name, "x": list(xs),
         "y": list(ys), "marker": {"size": 4}} for name, (xs, ys) in series.items()]
    if stated is not None:
        # A line across the samples drawn, named in the legend: the title stays short,
        # clear of the plot's toolbar at the top right.
        last = max((max(xs) for xs, _ in series.values() if len(xs)), default=1)
        data.append({"type": "scatter", "mode": "lines", "x": [0, last],
                     "y": [stated, stated], "name": f"SEMBAS estimate {stated:.3f}",
                     "hoverinfo": "name", "line": {"color": BOUNDARY, "dash": "dash"}})
    return {"data": data, "layout": {
        "title": {"text": "running volume estimate", "font": {"size": 14}, "x": 0.01,
                  "xanchor": "left"},
        "xaxis": {"title": {"text": "samples"}}, "yaxis": {"title": {"text": "success volume"},
                                                           "range": [0, 1.05]},
        "uirevision": "keep", "margin": {"l": 50, "r": 10, "t": 40, "b": 40},
        "legend": {"orientation": "h", "y": -0.3}}}


def race_track(trace: Any, title: str) -> dict[str, Any]:
    """Both cars' executed paths on the track, round-start markers (hover: actions),
    where the attacker passed, left the track or collided, and a round slider that moves
    both cars (plotly frames, so it works in a static file too)."""
    r_in, r_out = trace.r_inner, trace.r_outer
    angle = np.linspace(0, 2 * np.pi, 721)
    data: list[dict[str, Any]] = []
    for radius, name in ((r_in, "inner edge"), (r_out, "outer edge")):
        data.append({"type": "scatter", "mode": "lines", "name": name, "showlegend": False,
                     "x": (radius * np.cos(angle)).round(3).tolist(),
                     "y": (radius * np.sin(angle)).round(3).tolist(), "hoverinfo": "skip",
                     "line": {"color": "#444", "width": 2}})
    for who, path, starts, colour in (("attacker", trace.attacker, trace.round_starts, ATTACKER),
                                      ("defender", trace.defender, trace.round_starts, DEFENDER)):
        data.append({"type": "scatter", "mode": "lines", "name": f"{who} path",
                     "x": _col(path, 0, 3), "y": _col(path, 1, 3), "hoverinfo": "skip",
                     "line": {"color": colour, "width": 2}})
        marks = path[starts]
        data.append({"type": "scatter", "mode": "markers", "name": f"{who} at round start",
                     "showlegend": False, "x": _col(marks, 0, 3), "y": _col(marks, 1, 3),
                     "text": [r.hover(who) for r in trace.rounds],
                     "hovertemplate": "%{text}<extra></extra>",
                     "marker": {"size": 6, "color": colour, "line": {"color": "white",
                                                                     "width": 1}}})
    for event in trace.events:
        data.append({"type": "scatter", "mode": "markers+text", "name": event.label,
                     "x": [round(event.x, 3)], "y": [round(event.y, 3)],
                     "text": [event.label], "textposition": "top center",
                     "hovertemplate": f"{event.label} (round {event.round})<extra></extra>",
                     "marker": {"size": 14, "color": event.colour, "symbol": event.symbol,
                                "line": {"color": "black", "width": 1}}})
    cars = len(data)
    first = trace.round_starts[0]
    data.append({"type": "scatter", "mode": "markers", "name": "cars (slider)",
                 "x": [float(trace.attacker[first, 0]), float(trace.defender[first, 0])],
                 "y": [float(trace.attacker[first, 1]), float(trace.defender[first, 1])],
                 "marker": {"size": 13, "color": [ATTACKER, DEFENDER], "symbol": "square",
                            "line": {"color": "black", "width": 1}}, "hoverinfo": "skip"})
    frames, steps = [], []
    for k, start in enumerate(trace.round_starts):
        name = f"round {k + 1}"
        frames.append({"name": name, "traces": [cars], "data": [{
            "x": [float(trace.attacker[start, 0]), float(trace.defender[start, 0])],
            "y": [float(trace.attacker[start, 1]), float(trace.defender[start, 1])]}]})
        steps.append({"label": str(k + 1), "method": "animate", "args": [
            [name], {"mode": "immediate", "frame": {"duration": 0, "redraw": False},
                     "transition": {"duration": 0}}]})
    both = np.vstack([trace.attacker, trace.defender])
    pad = 2.5
    (x0, y0), (x1, y1) = both.min(axis=0) - pad, both.max(axis=0) + pad
    layout = {
        "title": {"text": title, "font": {"size": 13}, "x": 0.01, "xanchor": "left"},
        "xaxis": {"range": [float(x0), float(x1)], "title": {"text": "x (m)"}},
        "yaxis": {"range": [float(y0), float(y1)], "title": {"text": "y (m)"},
                  "scaleanchor": "x"},
        "margin": {"l": 50, "r": 10, "t": 40, "b": 40}, "hovermode": "closest",
        "legend": {"orientation": "h", "y": -0.45},
        "sliders": [{"active": 0, "steps": steps, "x": 0.05, "len": 0.9, "y": -0.1,
                     "currentvalue": {"prefix": "round ", "font": {"size": 12}},
                     "pad": {"t": 30}}]}
    return {"data": data, "layout": layout, "frames": frames}


def envelope_categories(points: np.ndarray, category: np.ndarray, labels: Sequence[str],
                        colours: Sequence[str], title: str) -> dict[str, Any]:
    """3D scatter of probe points coloured by which envelopes contain them."""
    data = []
    for k, (label, colour) in enumerate(zip(labels, colours)):
        pts = points[category == k]
        data.append({"type": "scatter3d", "mode": "markers", "name": f"{label} ({len(pts)})",
                     "x": _col(pts, 0), "y": _col(pts, 1), "z": _col(pts, 2),
                     "hoverinfo": "skip", "marker": {"size": 2.5, "color": colour,
                                                     "opacity": 0.7}})
    axis = {"range": [0, 1]}
    return {"data": data, "layout": {
        "title": {"text": title, "font": {"size": 13}, "x": 0.01, "xanchor": "left"}, "uirevision": "keep",
        "margin": {"l": 0, "r": 0, "t": 30, "b": 0}, "legend": {"x": 0, "y": 1},
        "scene": {"xaxis": {**axis, "title": {"text": AXES[0]}},
                  "yaxis": {**axis, "title": {"text": AXES[1]}},
                  "zaxis": {**axis, "title": {"text": AXES[2]}}, "aspectmode": "cube"}}}


def grouped_bars(groups: Sequence[str], series: dict[str, Sequence[float | None]], title: str,
                 ytitle: str) -> dict[str, Any]:
    return {"data": [{"type": "bar", "name": name, "x": list(groups), "y": list(values)}
                     for name, values in series.items()],
            "layout": {"barmode": "group", "title": {"text": title, "font": {"size": 13}, "x": 0.01, "xanchor": "left"},
                       "yaxis": {"title": {"text": ytitle}, "range": [0, 1.05]},
                       "margin": {"l": 50, "r": 10, "t": 40, "b": 80}, "uirevision": "keep"}}


def _col(arr: np.ndarray, i: int, digits: int = 5) -> list[float | None]:
    if arr.ndim != 2 or arr.shape[0] == 0 or i >= arr.shape[1]:
        return []
    values = np.round(arr[:, i].astype(float), digits)
    if np.isnan(values).any():  # gaps between line segments: JSON null
        return [None if v != v else v for v in values.tolist()]
    return values.tolist()  # type: ignore[no-any-return]
