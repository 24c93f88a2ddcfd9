"""Cohesion accrued from step 15 on, beside the whole-episode value, against a hand computation on a
hand-built two-drone episode whose gap violates cohesion at known steps (before and after step 15)."""

from __future__ import annotations

import math

import numpy as np
import torch
from tensordict import TensorDict

from swarmcast.core import keys
from swarmcast.dmpc.problem import DMPCConfig
from swarmcast.eval.summary import summarise_records
from swarmcast.sim.metrics import COHESION_FROM_STEP, MetricsConfig, episode_metrics

T = 24


def _episode(gaps: np.ndarray) -> TensorDict:
    """Two drones on the y axis, ``gaps[k]`` apart at step k = 0..T (no obstacle far away matters)."""
    pos = torch.zeros(1, T + 1, 2, 3, dtype=torch.float64)
    pos[0, :, 0, 1] = -torch.as_tensor(gaps) / 2
    pos[0, :, 1, 1] = torch.as_tensor(gaps) / 2
    return TensorDict({
        keys.AGENT_POS: pos, keys.AGENT_MASK: torch.ones(1, 2, dtype=torch.bool),
        keys.AGENT_REFERENCE: torch.zeros(1, T, 2, 3, 3, dtype=torch.float64),
        keys.SCENARIO_GOAL: torch.tensor([[20.0, 0.0, 0.0]], dtype=torch.float64),
        keys.OBSTACLE_CENTER: torch.tensor([[[50.0, 50.0, 0.0]]], dtype=torch.float64),
        keys.OBSTACLE_AXES: torch.tensor([[[1.0, 1.0, 1.0]]], dtype=torch.float64),
    }, batch_size=[1])


def test_cohesion_after_step_15_by_hand():
    dmpc = DMPCConfig()
    config = MetricsConfig.from_dmpc(dmpc)
    gaps = np.full(T + 1, dmpc.r_coh - 0.5)  # cohesive everywhere ...
    gaps[3] = dmpc.r_coh + 1.0  # ... but a start transient at step 3
    gaps[14] = dmpc.r_coh + 0.2  # ... step 14, the last one not counted
    gaps[15] = dmpc.r_coh + 0.3  # ... and steps 15 and 20, which count
    gaps[20] = dmpc.r_coh + 0.4

    def pen(v: float) -> float:
        return 2 * (dmpc.l_coh * v + dmpc.q_coh * v * v)  # both drones see the other as a neighbour

    metrics = episode_metrics(_episode(gaps), config)
    assert COHESION_FROM_STEP == 15
    assert math.isclose(float(metrics["cohesion"][0]), pen(1.0) + pen(0.2) + pen(0.3) + pen(0.4), rel_tol=1e-9)
    assert math.isclose(float(metrics["cohesion_after_15"][0]), pen(0.3) + pen(0.4), rel_tol=1e-9)
    # not part of the total
    assert math.isclose(float(metrics["total"][0]), float(sum(metrics[k][0] for k in (
        "migration", "effort", "safe_agent", "safe_obstacle", "cohesion"))), rel_tol=1e-12)


def test_summary_logs_cohesion_after_15_and_reads_older_episodes():
    dmpc = DMPCConfig()
    gaps = np.full(T + 1, dmpc.r_coh + 0.5)
    metrics = episode_metrics(_episode(gaps), MetricsConfig.from_dmpc(dmpc))

    def record(drop: bool) -> dict:
        m = {k: v[0] for k, v in metrics.items() if not (drop and k == "cohesion_after_15")}
        return {"metrics": m, "qp_failures": 0, "fallbacks": 0, "error_sum": torch.zeros(16),
                "squared_sum": torch.zeros(16), "error_count": 1.0}

    summary = summarise_records([record(False), record(False)])
    assert math.isclose(summary["cost/cohesion_after_15"], float(metrics["cohesion_after_15"][0]) / 1e5)
    assert summary["cost/cohesion_after_15"] < summary["cost/cohesion"]
    mixed = summarise_records([record(False), record(True)])  # an episode file from before the metric
    assert "cost/cohesion_after_15" not in mixed and "cost/total" in mixed
