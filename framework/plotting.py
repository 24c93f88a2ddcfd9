"""Figures people look at (matplotlib, Agg): distances over time (paper Fig. 5 q–r) and a top view
of the swarm's trajectories through the funnel.

Example:
    >>> from swarmcast.plotting import use_agg
    >>> use_agg()
"""

from __future__ import annotations

from typing import Any

import numpy as np
from tensordict import TensorDictBase

from swarmcast import keys


def use_agg() -> None:
    import matplotlib

    matplotlib.use("Agg", force=True)


def distance_over_time(metrics: TensorDictBase, dt: float, r_min: float, title: str = "DMPC oracle") -> Any:
    """Min / average / max neighbour distance against time (scenario mean and range)."""
    use_agg()
    import matplotlib.pyplot as plt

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
    import matplotlib.pyplot as plt
    from matplotlib.patches import Ellipse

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

