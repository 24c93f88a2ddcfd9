"""The demo's claim check fails for each way the message rows can break it."""

from __future__ import annotations

import pytest

from swarmcast.experiments.claims import message_rows_check


def _cell(label, total, collisions, latent="", reference=False):
    tags = {"latent_dim": latent, **({"reference": "true"} if reference else {})}
    return {"label": label, "tags": tags, "metrics": {"cost/total": total, "safety/collisions": collisions}}


ORACLE = _cell("DMPC", 100.0, 0, reference=True)


@pytest.mark.parametrize(("cells", "ok"), [
    ([ORACLE, _cell("VAE", 109.9, 0, "24"), _cell("EG", 300.0, 40)], True),   # sensing rows do not count
    ([ORACLE, _cell("VAE", 100.0, 1, "24")], False),                           # one collision
    ([ORACLE, _cell("VAE", 100.0, 0, "24"), _cell("VAE + EG", 110.5, 0, "24")], False),  # 10.5 % over
    ([_cell("VAE", 100.0, 0, "24")], False),                                   # no reference
    ([ORACLE, _cell("EG", 100.0, 0)], False),                                  # no message row
])
def test_the_check_passes_only_when_every_message_row_holds(cells, ok):
    line, passed = message_rows_check(cells)
    assert passed is ok
    assert line.startswith("message rows")


def test_the_line_names_the_rows_and_the_worst_excess():
    line, _ = message_rows_check([ORACLE, _cell("VAE", 103.0, 0, "24"), _cell("VAE + KKT", 107.0, 2, "24")])
    assert "VAE, VAE + KKT" in line and "2 collisions" in line and "+7.0%" in line
