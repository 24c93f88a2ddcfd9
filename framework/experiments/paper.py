"""The paper's published numbers (Tables I–X of ``control-aware-trajectory-prediction.tex``), for the
tables ``swarmcast tables`` prints next to ours. Costs in units of 1e5, distances and errors in metres.

Example:
    >>> from swarmcast.experiments.paper import TABLE_I
    >>> TABLE_I["DMPC"]["total"]
    3.24
"""

from __future__ import annotations

import itertools

COSTS = ("safe_agent", "safe_obstacle", "migration", "effort", "cohesion", "total")
SAFETY = ("min_distance", "avg_distance", "max_distance", "min_obstacle_distance")


def _costs(*values: float) -> dict[str, float]:
    return dict(zip(COSTS, values, strict=True))


def _safety(*values: float) -> dict[str, float]:
    return dict(zip(SAFETY, values, strict=True))


#: Table I: cost comparison between algorithms (nominal: L = 24, 5 Hz, no loss, σ = 0.004 m).
TABLE_I: dict[str, dict[str, float]] = {
    "LIA": _costs(0.0544, 0.638, 1.09, 1.17, 0.450, 3.40),
    "Y-Net": _costs(0, 0, 1.85, 2.04, 2.38, 6.27),
    "EG": _costs(0, 0, 1.19, 1.58, 1.87, 4.65),
    "VAE": _costs(0, 0, 1.17, 1.42, 1.79, 4.39),
    "EG + KKT": _costs(0, 0, 1.75, 1.91, 0.544, 4.20),
    "VAE + EG": _costs(0, 0, 1.22, 1.86, 1.10, 4.18),
    "VAE + KKT": _costs(0, 0, 1.15, 1.34, 0.971, 3.46),
    "VAE + EG + KKT": _costs(0, 0, 1.18, 1.51, 0.615, 3.30),
    "DMPC": _costs(0, 0, 1.16, 1.41, 0.673, 3.24),
}

#: Table II: trajectory prediction error per horizon step 1..16 (m).
TABLE_II: dict[str, list[float]] = {
    "LIA": [0.49, 0.50, 0.59, 0.65, 0.74, 0.81, 0.88, 0.98, 1.05, 1.13, 1.19, 1.27, 1.35, 1.42, 1.50, 1.58],
    "Y-Net": [0.37, 0.35, 0.37, 0.33, 0.36, 0.37, 0.42, 0.44, 0.45, 0.46, 0.40, 0.44, 0.40, 0.43, 0.44, 0.50],
    "EG": [0.34, 0.30, 0.28, 0.27, 0.26, 0.28, 0.28, 0.30, 0.32, 0.33, 0.35, 0.37, 0.38, 0.39, 0.40, 0.42],
    "VAE": [0.18, 0.15, 0.14, 0.14, 0.14, 0.15, 0.17, 0.18, 0.19, 0.20, 0.22, 0.24, 0.25, 0.27, 0.28, 0.30],
    "EG + KKT": [0.14, 0.12, 0.12, 0.12, 0.11, 0.13, 0.15, 0.16, 0.17, 0.17, 0.19, 0.22, 0.22, 0.24, 0.25, 0.27],
    "VAE + EG": [0.07, 0.05, 0.05, 0.05, 0.05, 0.05, 0.06, 0.07, 0.08, 0.09, 0.10, 0.10, 0.10, 0.11, 0.11, 0.12],
    "VAE + KKT": [0.06, 0.07, 0.05, 0.05, 0.05, 0.05, 0.07, 0.08, 0.08, 0.08, 0.09, 0.10, 0.11, 0.11, 0.10, 0.12],
    "VAE + EG + KKT": [0.06, 0.06, 0.05, 0.05, 0.04, 0.05, 0.06, 0.07, 0.08, 0.10, 0.10, 0.11, 0.10, 0.10, 0.10, 0.11],
}

#: Tables III/IV: latent size L (VAE + EG + KKT); "48" is the DMPC reference row.
LATENT_COSTS = {"6": _costs(0, 0, 1.21, 1.47, 1.30, 3.99), "18": _costs(0, 0, 1.19, 1.06, 1.25, 3.49),
                "24": _costs(0, 0, 1.18, 1.51, 0.615, 3.30), "30": _costs(0, 0, 1.24, 1.51, 0.533, 3.27),
                "DMPC (48)": _costs(0, 0, 1.16, 1.41, 0.673, 3.24)}
LATENT_SAFETY = {"6": _safety(0.16, 0.70, 3.99, 0.18), "18": _safety(0.19, 0.65, 3.84, 0.28),
                 "24": _safety(0.18, 0.66, 3.11, 0.26), "30": _safety(0.23, 0.70, 2.93, 0.21),
                 "DMPC (48)": _safety(0.24, 0.73, 2.91, 0.33)}
#: Tables V/VI: communication frequency (Hz).
FREQUENCY_COSTS = {"1.25": _costs(0, 0, 1.77, 0.936, 1.82, 4.52), "2.5": _costs(0, 0, 1.84, 1.92, 0.112, 3.87),
                   "5": _costs(0, 0, 1.18, 1.51, 0.615, 3.30)}
FREQUENCY_SAFETY = {"1.25": _safety(0.25, 0.73, 2.86, 0.30), "2.5": _safety(0.29, 0.63, 2.01, 0.31),
                    "5": _safety(0.18, 0.66, 3.11, 0.26)}
#: Tables VII/VIII: packet loss probability.
LOSS_COSTS = {"1/2": _costs(0, 0, 1.24, 1.39, 1.40, 4.02), "1/4": _costs(0, 0, 1.28, 1.45, 1.10, 3.84),
              "1/8": _costs(0, 0, 1.22, 1.39, 1.12, 3.73), "1/16": _costs(0, 0, 1.26, 1.37, 0.784, 3.42),
              "0": _costs(0, 0, 1.18, 1.51, 0.615, 3.30)}
LOSS_SAFETY = {"1/2": _safety(0.27, 0.68, 3.83, 0.33), "1/4": _safety(0.23, 0.73, 3.73, 0.10),
               "1/8": _safety(0.23, 0.67, 3.33, 0.29), "1/16": _safety(0.19, 0.72, 3.46, 0.19),
               "0": _safety(0.18, 0.66, 3.11, 0.26)}
#: Tables IX/X: measurement noise σ (m).
NOISE_COSTS = {"0.032": _costs(0, 0, 1.10, 1.31, 1.67, 4.08), "0.024": _costs(0, 0, 1.12, 1.35, 1.52, 3.98),
               "0.016": _costs(0, 0, 1.10, 1.29, 1.33, 3.72), "0.008": _costs(0, 0, 1.11, 1.35, 1.16, 3.61),
               "0.004": _costs(0, 0, 1.18, 1.51, 0.615, 3.30)}
NOISE_SAFETY = {"0.032": _safety(0.14, 0.67, 3.56, 0.31), "0.024": _safety(0.17, 0.74, 3.37, 0.12),
                "0.016": _safety(0.23, 0.71, 3.62, 0.31), "0.008": _safety(0.19, 0.74, 3.40, 0.22),
                "0.004": _safety(0.18, 0.66, 3.11, 0.26)}

#: sweep name → (table numbers, title, paper costs, paper safety).
SWEEPS: dict[str, tuple[str, str, dict[str, dict[str, float]], dict[str, dict[str, float]]]] = {
    "table1": ("I", "Cost comparison between algorithms", TABLE_I, {}),
    "latent": ("III/IV", "Sensitivity to the trajectory compression (latent size L)", LATENT_COSTS, LATENT_SAFETY),
    "frequency": ("V/VI", "Sensitivity to the communication frequency (Hz)", FREQUENCY_COSTS, FREQUENCY_SAFETY),
    "packet_loss": ("VII/VIII", "Sensitivity to the packet loss probability", LOSS_COSTS, LOSS_SAFETY),
    "noise": ("IX/X", "Sensitivity to the measurement noise (m)", NOISE_COSTS, NOISE_SAFETY),
}

#: The paper's reference (DMPC oracle) row per sweep: its label in the paper's tables.
REFERENCE_ROWS = {"latent": "DMPC (48)"}


def paper_reference_total(sweep: str) -> float:
    """The paper's oracle total cost (1e5) a sweep's paper ratios divide by (Table I's if the table has none)."""
    costs = SWEEPS[sweep][2]
    row = REFERENCE_ROWS.get(sweep, "DMPC")
    return (costs.get(row) or TABLE_I["DMPC"])["total"]


#: One comparison of an ordering: in ``sweep``, ``better`` has a lower ``metric`` than ``worse`` (per
#: episode: a cost in 1e5, ``ade`` in m), judged by the paired difference ``better − worse``; a label
#: ``"<sweep>:<label>"`` names a cell of another sweep (flown on the same scenarios).
Comparison = tuple[str, str, str, str]  # (sweep, better, worse, metric)


def _chain(sweep: str, labels: list[str], metric: str = "total") -> tuple[Comparison, ...]:
    """``labels[0] < labels[1] < …`` as consecutive comparisons."""
    return tuple((sweep, a, b, metric) for a, b in itertools.pairwise(labels))


_OTHERS = ("LIA", "Y-Net", "EG", "VAE", "EG + KKT", "VAE + EG", "VAE + KKT")
#: The paper's ten orderings (its cost and error claims; the "stays safe" parts are read from the
#: collision rates): number → (the claim, its comparisons).
ORDERINGS: dict[int, tuple[str, tuple[Comparison, ...]]] = {
    1: ("VAE + EG + KKT is better than every other predictor",
        tuple(("table1", "VAE + EG + KKT", other, "total") for other in _OTHERS)),
    2: ("LIA beats Y-Net and EG in total, and Y-Net has the largest total",
        (("table1", "LIA", "Y-Net", "total"), ("table1", "LIA", "EG", "total"),
         *(("table1", other, "Y-Net", "total") for other in (*_OTHERS, "VAE + EG + KKT")
           if other not in ("Y-Net", "LIA")))),
    3: ("VAE + EG + KKT is better than VAE + EG", (("table1", "VAE + EG + KKT", "VAE + EG", "total"),)),
    4: ("KKT improves each predictor", (("table1", "EG + KKT", "EG", "total"), ("table1", "VAE + KKT", "VAE", "total"),
                                        ("table1", "VAE + EG + KKT", "VAE + EG", "total"))),
    5: ("VAE + EG is better than EG", (("table1", "VAE + EG", "EG", "total"),)),
    6: ("Table II: fusing lowers the prediction error (the fused rows below VAE and EG)",
        (("table1", "VAE + EG", "VAE", "ade"), ("table1", "VAE + EG", "EG", "ade"),
         ("table1", "VAE + EG + KKT", "VAE + KKT", "ade"))),
    7: ("Latent size: the total grows as L shrinks", _chain("latent", ["30", "24", "18", "6"])),
    8: ("Frequency: the total grows as the rate drops", _chain("frequency", ["5", "2.5", "1.25"])),
    9: ("Packet loss: the total grows with loss, and loss 1/2 costs more than 2.5 Hz (the same message count)",
        (*_chain("packet_loss", ["0", "1/16", "1/8", "1/4", "1/2"]), ("frequency", "2.5", "packet_loss:1/2", "total"))),
    10: ("Noise: the total grows with the noise", _chain("noise", ["0.004", "0.008", "0.016", "0.024", "0.032"])),
}
