"""Prediction matrices against stepping the model; discretisations."""

import pytest
import torch

from swarmcast.sim.dynamics import ModelConfig, discrete_model, prediction_matrices, step


@pytest.mark.parametrize("discretisation", ["euler", "zoh"])
def test_prediction_matrices_match_stepping(discretisation):
    cfg = ModelConfig(discretisation=discretisation)
    A, B = discrete_model(cfg)
    A0, Lam = prediction_matrices(A, B, 16)
    A0v, Lamv = prediction_matrices(A, B, 16, output="velocity")
    gen = torch.Generator().manual_seed(0)
    x0 = torch.randn(6, dtype=torch.float64, generator=gen)
    U = torch.randn(16, 3, dtype=torch.float64, generator=gen)
    pos, vel = x0[:3], x0[3:]
    predicted = (A0 @ x0 + Lam @ U.reshape(-1)).reshape(16, 3)
    predicted_v = (A0v @ x0 + Lamv @ U.reshape(-1)).reshape(16, 3)
    for tau in range(16):
        pos, vel = step(A, B, pos, vel, U[tau])
        torch.testing.assert_close(predicted[tau], pos, atol=1e-12, rtol=0)
        torch.testing.assert_close(predicted_v[tau], vel, atol=1e-12, rtol=0)


def test_euler_numbers_and_structure():
    A, B = discrete_model(ModelConfig())
    assert abs(float(A[3, 0]) + 1.37417) < 1e-5
    assert abs(float(A[5, 5]) + 0.21373) < 1e-5
    assert abs(float(B[5, 2]) - 2.22222) < 1e-5
    _A0, Lam = prediction_matrices(A, B, 16)
    assert torch.count_nonzero(Lam[:3]) == 0  # p(k+1) does not depend on U
    assert torch.count_nonzero(Lam[:, -3:]) == 0  # u(k+15) affects no predicted position
    assert torch.linalg.matrix_rank(Lam) == 45
    torch.testing.assert_close(Lam[3:6, :3], torch.diag(torch.tensor([0.27483, 0.27483, 0.44444],
                                                                       dtype=torch.float64)), atol=1e-5, rtol=0)


def test_dc_gain_is_one_and_model_is_stable():
    for disc in ("euler", "zoh"):
        A, B = discrete_model(ModelConfig(discretisation=disc))
        assert torch.linalg.eigvals(A).abs().max() < 1
        target = torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
        pos, vel = torch.zeros(3, dtype=torch.float64), torch.zeros(3, dtype=torch.float64)
        for _ in range(200):
            pos, vel = step(A, B, pos, vel, target)
        torch.testing.assert_close(pos, target, atol=1e-8, rtol=0)


def test_zoh_matches_fine_integration():
    cfg = ModelConfig(discretisation="zoh")
    A, B = discrete_model(cfg)
    Af, Bf = discrete_model(ModelConfig(discretisation="euler", dt=0.2), dt=1e-4)
    x = torch.tensor([0.3, -0.1, 0.2, 0.5, 0.0, -0.4], dtype=torch.float64)
    u = torch.tensor([1.0, 0.5, -0.5], dtype=torch.float64)
    fine = x.clone()
    for _ in range(2000):
        fine = Af @ fine + Bf @ u
    torch.testing.assert_close(A @ x + B @ u, fine, atol=2e-4, rtol=0)


def test_bad_model_config_names_the_field():
    with pytest.raises(ValueError, match="tau_xy"):
        ModelConfig(tau_xy=-1).validate()
