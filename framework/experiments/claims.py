"""The paper's claim in miniature, checked on a Table I sweep: the rows that read messages (a
predictor with a message codec, alone or inside a fusion) fly collision-free, at a total cost close
to the oracle's (the reference cell).

``swarmcast reproduce --check`` (what ``make demo`` runs) exits 1 when the check fails, so the demo
is an end-to-end test of the claim and not only a printout.

Example:
    >>> cells = [{"label": "DMPC", "tags": {"reference": "true", "latent_dim": ""},
    ...           "metrics": {"cost/total": 100.0, "safety/collisions": 0}},
    ...          {"label": "codec", "tags": {"latent_dim": "24"},
    ...           "metrics": {"cost/total": 104.0, "safety/collisions": 0}},
    ...          {"label": "sensing", "tags": {"latent_dim": ""},
    ...           "metrics": {"cost/total": 150.0, "safety/collisions": 3}}]
    >>> line, ok = message_rows_check(cells)
    >>> ok, line
    (True, 'message rows (codec): 0 collisions, total at most +4.0% over DMPC (allowed: 0, +10%)')
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

#: How far above the oracle's total a message row may be (relative).
TOTAL_TOLERANCE = 0.10


def message_rows_check(cells: Sequence[dict[str, Any]], tolerance: float = TOTAL_TOLERANCE) -> tuple[str, bool]:
    """``(one line, passed)`` for the cells of a Table I sweep (``{"label", "tags", "metrics"}`` each).

    A message row is a cell whose predictor has a message codec (its ``latent_dim`` tag is set);
    the reference is the cell tagged ``reference: true``. Fails when a message row collides, costs
    more than ``(1 + tolerance)`` × the reference's total, or when either kind of cell is missing.
    """
    reference = [c for c in cells if str(c["tags"].get("reference")).lower() == "true"]
    messages = [c for c in cells if c["tags"].get("latent_dim") and c not in reference]
    if not reference or not messages:
        return "message rows: nothing to check (the sweep needs a reference cell and a message row)", False
    base = float(reference[0]["metrics"]["cost/total"])
    collisions = sum(int(c["metrics"]["safety/collisions"]) for c in messages)
    worst = max(float(c["metrics"]["cost/total"]) / base - 1.0 for c in messages)
    ok = collisions == 0 and worst <= tolerance
    names = ", ".join(c["label"] for c in messages)
    line = (f"message rows ({names}): {collisions} collisions, total at most {worst:+.1%} over "
            f"{reference[0]['label']} (allowed: 0, +{tolerance:.0%})")
    return line, ok
