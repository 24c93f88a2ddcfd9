"""The generic (dense, qpth-style) path: ``solve(..., backend="condensed")`` beside PIQP, per QP, on
three families of different shapes (``tests/qp_families.py``: the DMPC QP in dense form, a
bound-heavy family, qpth-style random problems), at batch 140 and 1400 for condensed and 140 for
PIQP (it solves one QP at a time, so its per-QP time does not depend on the batch), with the largest
error against a tight Clarabel solve on 20 QPs. One torch thread; the table printed at the end gives
the per-QP times and PIQP / condensed measured in the same session (``make bench``).
"""

import time

import pytest
import torch

from qp_families import FAMILIES
from swarmcast.qp import QPStatus, solve

RESULTS: dict[str, dict[str, float]] = {}


@pytest.fixture(scope="module", autouse=True)
def report():
    torch.set_num_threads(1)
    yield
    print("\ngeneric dense path, ms per QP (one thread), and the error against Clarabel (tol 1e-11):")
    for family, row in RESULTS.items():
        print(f"  {family:7s} condensed@140 {row['condensed_140']:7.3f}  condensed@1400 {row['condensed_1400']:7.3f}"
              f"  piqp@140 {row['piqp_140']:7.3f}  piqp / condensed x{row['piqp_140'] / row['condensed_140']:5.2f}"
              f" (@1400 x{row['piqp_140'] / row['condensed_1400']:5.2f})"
              f"  max error {row['error']:.1e}")


def per_qp_ms(fn, batch: int, rounds: int = 5) -> float:
    fn()
    best = min(_timed(fn) for _ in range(rounds))
    return 1e3 * best / batch


def _timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


@pytest.mark.bench
@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_generic_path_beside_piqp(benchmark, family):
    make = FAMILIES[family]
    small, large = make(140, seed=1), make(1400, seed=1)
    row = {"condensed_140": per_qp_ms(lambda: solve(*small, backend="condensed"), 140),
           "condensed_1400": per_qp_ms(lambda: solve(*large, backend="condensed"), 1400),
           "piqp_140": per_qp_ms(lambda: solve(*small, backend="piqp"), 140)}
    check = make(20, seed=2)
    ours, reference = solve(*check, backend="condensed"), solve(*check, backend="clarabel", tol=1e-11)
    sure = reference.status == int(QPStatus.SOLVED)
    scale = 1.0 + reference.x[sure].abs().amax(-1)
    row["error"] = float(((ours.x[sure] - reference.x[sure]).abs().amax(-1) / scale).max())
    row["solved"] = float((ours.status == int(QPStatus.SOLVED)).double().mean())
    RESULTS[family] = row
    benchmark.extra_info.update(row)
    benchmark.pedantic(lambda: solve(*small, backend="condensed"), rounds=1, iterations=1)
