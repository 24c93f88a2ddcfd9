"""``swarmcast.qp.solve`` refuses bad whole-call arguments with one ``ValueError`` naming the argument on
every backend, returns an empty solution for a batch of 0, and flags a non-symmetric ``Q`` the same way on
every backend; ``SwarmEnv`` refuses an empty scenario batch or a scenario without drones."""

from __future__ import annotations

import pytest
import torch

from swarmcast.qp import BACKENDS, QPStatus, solve

F64 = torch.float64


def box_qp(batch: int = 1, dtype: torch.dtype = F64) -> tuple[torch.Tensor, ...]:
    """``min ½‖x‖² - 1ᵀx  s.t.  x ≤ 0.5`` (solution 0.5, 0.5), batched ``[batch, ...]``."""
    Q = torch.eye(2, dtype=dtype).expand(batch, 2, 2).clone()
    return Q, -torch.ones(batch, 2, dtype=dtype), torch.eye(2, dtype=dtype), 0.5 * torch.ones(2, dtype=dtype)


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_batch_of_zero_returns_an_empty_solution(backend: str):
    sol = solve(*box_qp(batch=0), backend=backend)
    assert sol.x.shape == (0, 2) and sol.status.shape == (0,) and sol.ineq_dual.shape == (0, 2)
    assert sol.eq_dual.shape == (0, 0) and sol.objective.shape == (0,) and sol.message == []
    assert sol.ok.shape == (0,)


@pytest.mark.parametrize("backend", BACKENDS)
def test_mixed_dtypes_name_the_argument(backend: str):
    Q, q, G, h = box_qp()
    with pytest.raises(ValueError, match=r"QP argument Q has dtype torch\.float32 but q has torch\.float64"):
        solve(Q.float(), q, G, h, backend=backend)
    with pytest.raises(ValueError, match=r"QP argument h has dtype torch\.float32"):
        solve(Q, q, G, h.float(), backend=backend)


@pytest.mark.parametrize("backend", BACKENDS)
def test_integer_dtypes_name_the_argument(backend: str):
    Q, q, G, h = (t.long() for t in box_qp())
    with pytest.raises(ValueError, match=r"QP argument q has dtype torch\.int64: QP data must be floating point"):
        solve(Q, q, G, h, backend=backend)


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_non_symmetric_q_is_invalid_input_on_every_backend(backend: str):
    Q, q, G, h = box_qp(batch=3)
    Q[1, 0, 1] = 1.0  # sample 1 only; condensed used to solve ½(Q + Qᵀ) and report SOLVED
    sol = solve(Q, q, G, h, backend=backend)
    assert sol.status.tolist() == [QPStatus.SOLVED, QPStatus.INVALID_INPUT, QPStatus.SOLVED]
    assert any("Q is not symmetric" in message for message in sol.message)
    assert torch.allclose(sol.x[[0, 2]], torch.full((2, 2), 0.5, dtype=F64), atol=1e-5)
    assert torch.equal(sol.x[1], torch.zeros(2, dtype=F64))


def test_an_env_without_scenarios_is_refused():
    from swarmcast.sim.env import SwarmEnv
    from swarmcast.sim.scenario import ScenarioConfig, sample_scenarios

    with pytest.raises(ValueError, match=r"scenarios is empty \(S = 0\)"):
        SwarmEnv(sample_scenarios([], ScenarioConfig()), max_steps=3)


def test_an_env_with_a_scenario_without_drones_is_refused():
    from swarmcast.core import keys
    from swarmcast.sim.env import SwarmEnv
    from swarmcast.sim.scenario import ScenarioConfig, sample_scenarios

    scenarios = sample_scenarios([3, 4], ScenarioConfig())
    scenarios[keys.AGENT_MASK][1] = False
    with pytest.raises(ValueError, match=r"scenario 1 \(seed 4\) has no drones"):
        SwarmEnv(scenarios, max_steps=3)
    none = scenarios.apply(lambda t: t[:, :0] if t.dim() > 1 and t.shape[1] == scenarios[keys.AGENT_MASK].shape[1]
                           else t, batch_size=[2])
    with pytest.raises(ValueError, match=r"has no drones"):
        SwarmEnv(none, max_steps=3)
