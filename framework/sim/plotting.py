"""Figures people look at (matplotlib, Agg): distances over time (paper Fig. 5 q–r) and a top view
of the swarm's trajectories through the funnel.

Example:
    >>> from swarmcast.sim.plotting import use_agg
    >>> use_agg()
"""

from __future__ import annotations

from typing import Any

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.animation import FuncAnimation, PillowWriter
from matplotlib.patches import Ellipse
from tensordict import TensorDictBase

from swarmcast.core import keys


def use_agg() -> None:
    matplotlib.use("Agg", force=True)


def distance_over_time(metrics: TensorDictBase, dt: float, r_min: float, title: str = "DMPC oracle") -> Any:
    """Min / average / max neighbour distance against time (scenario mean and range)."""
    use_agg()

    fig, ax = plt.subplots(figsize=(7, 3.6))
    for name, colour in (("min_distance_t", "tab:red"), ("avg_distance_t", "tab:blue"),
                         ("max_distance_t", "tab:green")):
        series = metrics[name].double().numpy()
        t = np.arange(1, series.shape[1] + 1) * dt
        ax.plot(t, series.mean(0), color=colour, label=name.replace("_t", "").replace("_", " "))
        ax.fill_between(t, series.min(0), series.max(0), color=colour, alpha=0.15)
    obs = metrics["min_obstacle_distance_t"].double().numpy()
    ax.plot(np.arange(1, obs.shape[1] + 1) * dt, obs.mean(0), color="tab:gray", ls="--", label="min obstacle")
    ax.axhline(r_min, color="k", lw=0.8, ls=":", label=f"r_min = {r_min} m")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("distance [m]")
    ax.set_title(f"{title}: distances over time ({metrics.batch_size[0]} scenarios)")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_ylim(bottom=0)
    fig.tight_layout()
    return fig


def top_view(episodes: TensorDictBase, index: int = 0, title: str = "DMPC oracle") -> Any:
    """x–y trajectories of one episode with the obstacles' cross-sections at z = 0."""
    use_agg()

    ep = episodes[index]
    pos = ep[keys.AGENT_POS].double().numpy()  # [T+1,N,3]
    mask = ep[keys.AGENT_MASK].numpy()
    fig, ax = plt.subplots(figsize=(8, 4.2))
    for c, a in zip(ep[keys.OBSTACLE_CENTER].double().numpy(), ep[keys.OBSTACLE_AXES].double().numpy(),
                    strict=True):
        frac = 1 - (c[2] / a[2]) ** 2
        if frac > 0:
            ax.add_patch(Ellipse((c[0], c[1]), 2 * a[0] * np.sqrt(frac), 2 * a[1] * np.sqrt(frac),
                                 color="0.6", alpha=0.6))
    for i in np.nonzero(mask)[0]:
        ax.plot(pos[:, i, 0], pos[:, i, 1], lw=1)
        ax.plot(pos[0, i, 0], pos[0, i, 1], "k.", ms=4)
    goal = ep[keys.SCENARIO_GOAL].double().numpy()
    ax.plot(goal[0], goal[1], "r*", ms=12, label="goal")
    ax.set_xlim(-1, max(22.0, float(pos[..., 0][:, mask].max()) + 1))
    ax.set_ylim(-6, 6)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    seed = int(ep[keys.SCENARIO_SEED])
    ax.set_title(f"{title}: top view, scenario seed {seed}, {int(mask.sum())} drones")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    return fig



def error_vs_horizon(errors: dict[str, Any], title: str = "prediction error") -> Any:
    """Mean Euclidean error (m) against horizon step, one line per method (``{name: [P] array}``)."""
    use_agg()

    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    for name, values in errors.items():
        values = np.asarray(values, dtype=float)
        ax.plot(np.arange(1, len(values) + 1), values, "o-", ms=3, label=name)
    ax.set_xlabel("horizon step")
    ax.set_ylabel("mean Euclidean error [m]")
    ax.set_title(title)
    ax.legend(fontsize=7, ncol=2)
    ax.set_ylim(bottom=0)
    fig.tight_layout()
    return fig


def distance_comparison(rows: dict[str, dict[str, float]]) -> Any:
    """Paper Fig. 4: min/avg/max agent–agent and min agent–obstacle distance (m) per method."""
    use_agg()

    names = list(rows)
    x = np.arange(len(names))
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 3.8))
    for offset, (key, label) in zip((-0.27, 0.0, 0.27), (("distance/min_distance", "min"),
                                                          ("distance/avg_distance", "average"),
                                                          ("distance/max_distance", "max")), strict=True):
        left.bar(x + offset, [rows[n].get(key, np.nan) for n in names], width=0.26, label=label)
    right.bar(x, [rows[n].get("distance/min_obstacle_distance", np.nan) for n in names], color="tab:gray")
    for ax, title in ((left, "agent–agent distance [m]"), (right, "min agent–obstacle distance [m]")):
        ax.set_xticks(x, names, rotation=35, ha="right", fontsize=8)
        ax.set_title(title)
    left.legend(fontsize=8)
    fig.tight_layout()
    return fig


def distances_per_method(series: dict[str, dict[str, Any]], dt: float, r_min: float) -> Any:
    """Paper Fig. 5: agent–agent (min/avg/max) and min agent–obstacle distance over time in one
    scenario, one panel per method (``{name: {"min_distance_t": [T], ...}}``)."""
    use_agg()

    n = len(series)
    cols = 3
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 2.6 * rows), squeeze=False, sharey=True)
    for ax, (name, s) in zip(axes.flat, series.items(), strict=False):
        t = np.arange(1, len(np.asarray(s["min_distance_t"])) + 1) * dt
        for key, colour in (("min_distance_t", "tab:red"), ("avg_distance_t", "tab:blue"),
                            ("max_distance_t", "tab:green"), ("min_obstacle_distance_t", "tab:gray")):
            ax.plot(t, np.asarray(s[key], dtype=float), color=colour, lw=1,
                    label=key.replace("_t", "").replace("_", " "))
        ax.axhline(r_min, color="k", lw=0.6, ls=":")
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("time [s]", fontsize=8)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=6)
    axes.flat[0].set_ylabel("distance [m]")
    fig.tight_layout()
    return fig


def animate_episode(pos: Any, mask: Any, centre: Any, axes_len: Any, goal: Any, path: Any,
                    title: str = "episode", every: int = 2, fps: int = 10) -> Any:
    """Write a GIF of one episode (top x–y and side x–z views) to ``path``; returns the path.

    ``pos [T+1,N,3]``, ``mask [N]``, obstacles ``centre``/``axes_len [M,3]``, ``goal [3]`` (numpy or torch).
    """
    use_agg()

    pos, mask = np.asarray(pos, dtype=float), np.asarray(mask, dtype=bool)
    centre, axes_len, goal = (np.asarray(a, dtype=float) for a in (centre, axes_len, goal))
    real = pos[:, mask]
    fig, (top, side) = plt.subplots(2, 1, figsize=(7, 5.2))
    for ax, (a, b), name in ((top, (0, 1), "top (x–y)"), (side, (0, 2), "side (x–z)")):
        for c, r in zip(centre, axes_len, strict=True):
            ax.add_patch(Ellipse((c[a], c[b]), 2 * r[a], 2 * r[b], color="0.6", alpha=0.5))
        ax.plot(goal[a], goal[b], "r*", ms=10)
        ax.set_xlim(min(-1.0, real[..., 0].min() - 0.5), max(22.0, real[..., 0].max() + 0.5))
        lo, hi = real[..., b].min() - 0.5, real[..., b].max() + 0.5
        ax.set_ylim(min(lo, -2.0), max(hi, 2.0))
        ax.set_aspect("equal")
        ax.set_title(name, fontsize=8)
    dots = [top.plot([], [], "o", ms=3, color="tab:blue")[0], side.plot([], [], "o", ms=3, color="tab:blue")[0]]
    stamp = fig.suptitle(title)

    def draw(frame: int):
        p = real[frame]
        dots[0].set_data(p[:, 0], p[:, 1])
        dots[1].set_data(p[:, 0], p[:, 2])
        stamp.set_text(f"{title}  t = {frame * 0.2:.1f} s")
        return dots

    frames = range(0, real.shape[0], max(1, every))
    FuncAnimation(fig, draw, frames=frames, blit=False).save(str(path), writer=PillowWriter(fps=fps))
    plt.close(fig)
    return path


def frontier_figure(series: dict[str, dict[str, Any]], title: str = "frontier") -> Any:
    """Total cost and collision rate against bits per second per link (log x), one line per method.

    ``series``: ``{method: {"bits": [B], "total": [B], "total_low": [B], "total_high": [B], "rate": [B],
    "rate_low": [B], "rate_high": [B], "control": bool, "failed": [B] bool}}`` (rates in [0, 1]; nan
    where unknown). Control rows are dashed; a failed cell is marked with an ``x``.
    """
    use_agg()

    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4))
    for n, (name, s) in enumerate(series.items()):
        colour = f"C{n % 10}"
        bits = np.asarray(s["bits"], dtype=float)
        style = "--" if s.get("control") else "-"
        failed = np.asarray(s.get("failed", [False] * len(bits)), dtype=bool)
        for ax, key in ((left, "total"), (right, "rate")):
            y = np.asarray(s[key], dtype=float)
            lo, hi = np.asarray(s[f"{key}_low"], dtype=float), np.asarray(s[f"{key}_high"], dtype=float)
            ax.plot(bits, y, style, marker="o", ms=3, color=colour, label=name)
            ax.fill_between(bits, np.where(np.isnan(lo), y, lo), np.where(np.isnan(hi), y, hi), color=colour,
                            alpha=0.12)
            if failed.any():
                ax.plot(bits[failed], np.nan_to_num(y[failed]), "x", ms=8, color=colour)
    for ax, label in ((left, "total cost [1e5]"), (right, "episodes with a collision")):
        ax.set_xscale("log")
        ax.set_xlabel("bits per second per link")
        ax.set_ylabel(label)
    right.set_ylim(-0.02, 1.02)
    left.set_title(f"{title}: total cost (95 % interval)", fontsize=9)
    right.set_title(f"{title}: collision rate (Wilson 95 %)", fontsize=9)
    right.legend(fontsize=7, ncol=1, loc="upper right")
    fig.tight_layout()
    return fig
