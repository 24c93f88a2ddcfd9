"""A closed-loop cell's summaries: the logged metrics of its episode records, its console line and its
figures::

    cost/{migration,effort,safe_agent,safe_obstacle,cohesion,total} (units of 1e5, scenario mean),
    cost/cohesion_after_15 (cohesion accrued from step 15 on, the same units),
    cost_std/·, distance/{min,avg,max}_distance, distance/min_obstacle_distance (m), safety/collisions,
    episode/success_rate, qp/failures, pred/fallbacks, pred/through_obstacle, pred/error_step_{1..16},
    pred/rmse_step_{h} (m), pred/ade

Example:
    >>> from swarmcast.eval.summary import prediction_errors
    >>> prediction_errors([])[0].shape
    torch.Size([16])
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict

from swarmcast.sim.metrics import summarise
from swarmcast.sim.plotting import distance_over_time, error_vs_horizon


def format_summary(row: str, summary: dict[str, float], out_dir: Path) -> str:
    """One line for the console: costs, safety, success and prediction error of one cell."""
    return (f"{row}: total cost {summary['cost/total']:.3f}e5 (migration {summary['cost/migration']:.3f}, "
            f"effort {summary['cost/effort']:.3f}, cohesion {summary['cost/cohesion']:.3f}), min/avg/max distance "
            f"{summary['distance/min_distance']:.3f}/{summary['distance/avg_distance']:.3f}/"
            f"{summary['distance/max_distance']:.3f} m, min obstacle {summary['distance/min_obstacle_distance']:.3f} m,"
            f" collisions {summary['safety/collisions']:.0f}, success {summary['episode/success_rate']:.0%}, "
            f"prediction ADE {summary['pred/ade']:.3f} m, QP failures {summary['qp/failures']:.0f}, "
            f"fallbacks {summary['pred/fallbacks']:.0f} ({out_dir})")


def prediction_errors(records: list[dict[str, Any]]) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-horizon-step mean Euclidean error and RMSE (m) over every prediction of the episodes."""
    count = sum(r["error_count"] for r in records)
    if count == 0:
        P = records[0]["error_sum"].shape[0] if records else 16
        return torch.full((P,), float("nan")), torch.full((P,), float("nan"))
    total = torch.stack([r["error_sum"] for r in records]).sum(0)
    squared = torch.stack([r["squared_sum"] for r in records]).sum(0)
    return total / count, (squared / count).sqrt()


def summarise_records(records: list[dict[str, Any]]) -> dict[str, float]:
    """The logged summary (see the module docstring) of per-episode records."""


    # keys every record has (a cell resumed across a new metric mixes older episode files in)
    scalar = [k for k, v in records[0]["metrics"].items() if v.dim() == 0 and all(k in r["metrics"] for r in records)]
    metrics = TensorDict({k: torch.stack([r["metrics"][k] for r in records]) for k in scalar},
                         batch_size=[len(records)])
    out = summarise(metrics)
    out["qp/failures"] = float(sum(r["qp_failures"] for r in records))
    out["pred/fallbacks"] = float(sum(r["fallbacks"] for r in records))
    out["pred/through_obstacle"] = float(sum(r.get("inside_obstacle", 0.0) for r in records))
    mean, rmse = prediction_errors(records)
    for h in range(mean.shape[0]):
        out[f"pred/error_step_{h + 1}"] = float(mean[h])
        out[f"pred/rmse_step_{h + 1}"] = float(rmse[h])
    out["pred/ade"] = float(mean.mean())
    for k in ("total", "migration", "effort", "safe_agent", "safe_obstacle", "cohesion", "cohesion_after_15"):
        if k not in metrics.keys():  # episodes recorded before the metric existed
            continue
        values = metrics[k].double() / 1e5
        out[f"cost_std/{k}"] = float(values.std()) if len(records) > 1 else 0.0
    return out


def figures(records: list[dict[str, Any]], cfg: Any, row: str) -> list[tuple[Any, str]]:
    """``(figure, artifact name)`` of a cell: distances over time and the prediction error by horizon step."""


    series = {k: torch.stack([r["metrics"][k] for r in records]) for k in
              ("min_distance_t", "avg_distance_t", "max_distance_t", "min_obstacle_distance_t")}
    metrics = TensorDict(series, batch_size=[len(records)])
    mean, _ = prediction_errors(records)
    return [(distance_over_time(metrics, cfg.model.dt, cfg.dmpc.r_min, row), "plots/distance_over_time.png"),
            (error_vs_horizon({row: mean}, "closed-loop prediction error"), "plots/error_vs_horizon.png")]
