"""The generic (dense, qpth-style) path of the condensed solver against Clarabel on each QP family
of ``tests/qp_families.py``: where Clarabel is sure (SOLVED at tight tolerances), condensed is
SOLVED with the same solution within 1e-6."""

import pytest
import torch

from qp_families import FAMILIES
from swarmcast.qp import QPStatus, solve

TIGHT = {"tol": 1e-11}


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_condensed_matches_clarabel_on_each_family(family, one_thread):
    problem = FAMILIES[family](batch=8, seed=5)
    ours = solve(*problem, backend="condensed")
    reference = solve(*problem, backend="clarabel", **TIGHT)
    sure = reference.status == int(QPStatus.SOLVED)
    assert int(sure.sum()) >= 6, reference.status
    assert (ours.status[sure] == int(QPStatus.SOLVED)).all(), ours.status
    scale = 1.0 + reference.x[sure].abs().amax(-1)
    error = ((ours.x[sure] - reference.x[sure]).abs().amax(-1) / scale).max()
    assert float(error) <= 1e-6, float(error)
    assert torch.allclose(ours.objective[sure], reference.objective[sure], rtol=1e-8, atol=1e-8)
