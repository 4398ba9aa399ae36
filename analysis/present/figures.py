"""Matplotlib figures (Agg backend) for reports, returned as PNG bytes."""

from __future__ import annotations

import io
from typing import Any, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import LogNorm  # noqa: E402

import sim  # noqa: E402

from analysis.present.exploration import ExplorationView  # noqa: E402
from analysis.present.replay import Replay  # noqa: E402
from analysis.explain.explanations import Explanation  # noqa: E402
from analysis.tables import OBJECTIVE_LABELS  # noqa: E402


def png(fig: plt.Figure) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def top_features_png(exp: Explanation, k: int = 15, title: str | None = None) -> bytes:
    top = exp.top(k)[::-1]
    fig, ax = plt.subplots(figsize=(6, 0.28 * len(top) + 1))
    ax.barh([n for n, _ in top], [v for _, v in top], color="#3b75af")
    ax.set_xlabel("mean |SHAP|")
    ax.set_title(title or f"{exp.planner} / {exp.target} (experiment {exp.experiment})")
    return png(fig)


def heatmaps(exp: Explanation) -> bytes:
    maps = exp.heatmaps(player=1)
    objs = list(maps) or ["Prog"]
    positive = [m[m > 0] for m in maps.values() if (m > 0).any()]
    lo = min(float(p.min()) for p in positive) if positive else 1e-9
    hi = max(float(p.max()) for p in positive) if positive else 1.0
    fig, axes = plt.subplots(1, len(objs), figsize=(3.4 * len(objs), 3.2), squeeze=False)
    image = None
    for ax, obj in zip(axes[0], objs):
        grid = maps.get(obj, np.zeros((9, 9)))
        image = ax.imshow(np.where(grid > 0, grid, np.nan), cmap="viridis",
                          norm=LogNorm(vmin=lo, vmax=max(hi, lo * 1.0001)), origin="upper")
        ax.set_title(f"{OBJECTIVE_LABELS.get(obj, obj)} ({obj}1)")
        ax.set_xticks(range(9), [str(i) for i in range(1, 10)])
        ax.set_yticks(range(9), [str(i) for i in range(1, 10)])
        ax.set_xlabel("defender action m")
        ax.set_ylabel("attacker action n")
    if image is not None:
        fig.colorbar(image, ax=axes[0].tolist(), shrink=0.8, label="summed mean |SHAP| (log)")
    fig.suptitle(f"cost-entry importance: {exp.planner} / {exp.target}")
    return png(fig)


def series_labels(exps: Sequence[Explanation]) -> list[str]:
    """A legend label per explanation: planner and experiment, and the rule set where
    more than one is drawn (else two series read "scalar exp2" alike)."""
    several = len({e.rules for e in exps}) > 1
    return [f"{e.planner} exp{e.experiment}" + (f", {e.rules}" if several else "")
            for e in exps]


def by_round(exps: Sequence[Explanation]) -> bytes:
    fig, ax = plt.subplots(figsize=(6, 3))
    drawn = [e for e in exps if e.by_round]
    for e, label in zip(drawn, series_labels(drawn)):
        rounds = sorted(e.by_round)
        ax.plot(rounds, [e.by_round[r] for r in rounds], marker=".", label=label)
    ax.set_xlabel("round")
    ax.set_ylabel("importance (sum of mean |SHAP|)")
    ax.set_title(f"importance over time: {exps[0].target}" if exps else "importance over time")
    ax.legend(fontsize=8)
    return png(fig)


def _track(ax: plt.Axes) -> None:
    c = sim.DEFAULT_CONFIG.costs
    t = np.linspace(0, 2 * np.pi, 400)
    for r, style in ((c.r_inner, "k-"), (c.r_outer, "k-"), (c.r_center, "k:")):
        ax.plot(r * np.cos(t), r * np.sin(t), style, lw=0.8)
    ax.set_aspect("equal")


def boundary_view(view: ExplorationView, overlay: tuple[np.ndarray, np.ndarray] | None = None
                  ) -> bytes:
    """Three 2-D projections and a 3-D view: samples (success green, failure red),
    boundary points with surface vectors, and grid outcomes (squares) when given."""
    dims = view.dims
    pairs = [(0, 1), (0, 2), (1, 2)] if dims >= 3 else [(0, 1)]
    fig = plt.figure(figsize=(13, 3.6))
    names = list(view.domain.names) if getattr(view.domain, "names", None) else \
        [f"x{i + 1}" for i in range(dims)]
    cols = len(pairs) + (1 if dims >= 3 else 0)
    for k, (i, j) in enumerate(pairs):
        ax = fig.add_subplot(1, cols, k + 1)
        _scatter(ax, view, overlay, (i, j))
        ax.set_xlabel(names[i] + " (normalised)")
        ax.set_ylabel(names[j] + " (normalised)")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
    if dims >= 3:
        ax3 = fig.add_subplot(1, cols, cols, projection="3d")
        _scatter(ax3, view, overlay, (0, 1, 2))
        ax3.set_xlabel(names[0])
        ax3.set_ylabel(names[1])
        ax3.set_zlabel(names[2])
    fig.suptitle(view.name)
    fig.subplots_adjust(wspace=0.32)  # room for each projection's y label
    return png(fig)


def _scatter(ax: plt.Axes, view: ExplorationView,
             overlay: tuple[np.ndarray, np.ndarray] | None, axes: tuple[int, ...]) -> None:
    sel = list(axes)
    if len(view.points):
        for cls, colour in ((True, "#2ca02c"), (False, "#d62728")):
            pts = view.points[view.classes == cls][:, sel]
            if len(pts):
                ax.scatter(*pts.T, s=5, c=colour, alpha=0.35,  # type: ignore[misc]
                           label="success" if cls else "failure")
    if overlay is not None and len(overlay[0]):
        pts, outcome = overlay
        edges = [("#2ca02c" if ok else "#d62728") for ok in outcome]
        ax.scatter(*pts[:, sel].T, s=18, marker="s", facecolors="none",  # type: ignore[misc]
                   edgecolors=edges, linewidths=0.7, label="grid")
    if len(view.boundary_points):
        b = view.boundary_points[:, sel]
        ax.scatter(*b.T, s=8, c="#1f3b73", label="boundary")  # type: ignore[misc]
        if len(view.surface):
            n = view.surface[:, sel] * 0.05
            style: dict[str, Any] = ({} if len(sel) == 3 else {
                "angles": "xy", "scale_units": "xy", "scale": 1, "width": 0.003})
            ax.quiver(*b.T, *n.T, color="#1f3b73", linewidth=0.5, **style)
    if len(sel) == 2:
        ax.legend(fontsize=6, loc="upper right")


def edge_case(title: str, success: Replay, failure: Replay, metric: str) -> bytes:
    """The two races of an edge pair drawn on the track, side by side."""
    fig, axes = plt.subplots(1, 2, figsize=(9, 4.5))
    for ax, rep, label in ((axes[0], success, "success"), (axes[1], failure, "failure")):
        _track(ax)
        ax.plot(*rep.attacker_path.T, color="#d62728", lw=1.2, label="attacker")
        ax.plot(*rep.defender_path.T, color="#1f77b4", lw=1.2, label="defender")
        ax.plot(*rep.attacker_path[0], "o", color="#d62728")
        ax.plot(*rep.defender_path[0], "o", color="#1f77b4")
        w = ", ".join(f"{x:.3f}" for x in rep.weights)
        ax.set_title(f"{label}: theta=({w})\n{metric} "
                     f"{'success' if rep.classification(metric) else 'failure'} on replay",
                     fontsize=8)
        ax.legend(fontsize=7, loc="lower left")
    fig.suptitle(title, fontsize=9)
    return png(fig)


def boundary_view_3d(view: ExplorationView, max_drawn: int = 6000) -> dict[str, Any]:
    """The viewer's rotatable 3D view of one exploration (plotly figure dict), in weight
    units: samples by class, boundary points and surface normals. At most ``max_drawn``
    samples are drawn (an even subset), so a report of a huge log stays small."""
    from analysis.present.plotly import BoundarySet, PointSet, weight_space_3d

    dom = view.domain
    pts = dom.to_weights(view.points) if len(view.points) else np.empty((0, view.dims))
    keep = np.arange(len(pts))
    if len(keep) > max_drawn:
        keep = np.linspace(0, len(pts) - 1, max_drawn).astype(int)
    phases = [view.phases[i] if i < len(view.phases) else "?" for i in keep]
    samples = PointSet(pts[keep], view.classes[keep], phases, [None] * len(keep))
    boundary = None
    if len(view.boundary_points):
        b = dom.to_weights(view.boundary_points)
        if len(view.surface) == len(view.boundary_points):
            n = view.surface / np.subtract(dom.upper, dom.lower)
            n = n / np.linalg.norm(n, axis=1, keepdims=True).clip(1e-12)
        else:
            n = np.empty((0, view.dims))
        boundary = BoundarySet(b, n, estimated=False)
    return weight_space_3d(samples, boundary, title=view.name, uirevision=view.name)
