"""The frontier: per method, total cost and collision rate against bits per second per link, and
each method's breaking point, from the records of the bandwidth sweeps.

A sweep cell is placed by its tags: ``bits_per_second`` (per directed link; a cell without it is
listed as not placed), ``axis`` (rate, loss, burst, delay, bits; ``"?"`` when absent), its method
(``method``, else ``row``, else its label) and ``control: "true"`` for a no-learning control row.
Every point carries the total cost (mean ± 95 % interval, :func:`~swarmcast.experiments.stats.mean_interval`),
the collision rate (episodes with ≥ 1 collision, Wilson) and the worst minimum E-distance. A cell
that failed (QP failures, a non-finite total) stays in its method's rows, marked failed, and is
never safe.

**Breaking point** (:func:`breaking_point`). A cell is *safe* when it did not fail and, on every test
scenario of every training seed, it had no collision and a minimum E-distance ≥ ``r_min``. A
method's breaking point is the least bits/s ``b`` among its cells such that **every** cell with
bits/s ≥ ``b`` is safe. So in a non-monotone sweep an unsafe cell above a safe one pushes the
breaking point above the unsafe cell, and two cells at the same bits/s (from two axes) must both be
safe. None ("never") when the method's highest-bits/s cell is unsafe (or it has no cell). It is
given over all the method's cells and per axis.

**Beside the ideal channel** (``safe_vs_ideal``). The rule above asks the radio for more than the
controller gives: when the ideal-channel control row itself (the DMPC oracle with fresh plans, the
sweeps' reference cells) collides on some test scenario, no cell of any method is ever safe. The
second rule is paired: a cell is safe beside the ideal channel when it did not fail and, on every
test scenario the ideal-channel control flies safely (no collision, minimum E-distance ≥ ``r_min``),
it is safe too. The scenarios the controller loses by itself are left out, and only those. With no
reference control cell among the records, the second rule is the first.

Example:
    >>> from swarmcast.experiments.frontier import breaking_point
    >>> breaking_point([(100.0, False), (200.0, True), (400.0, True)])
    200.0
    >>> breaking_point([(100.0, True), (200.0, False), (400.0, True)]) # not monotone: above the unsafe cell
    400.0
    >>> print(breaking_point([(100.0, True), (400.0, False)]))
    None
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Literal

from swarmcast.core.files import atomic_save_figure, atomic_write_text
from swarmcast.experiments import stats
from swarmcast.experiments.tables import Cell, collect_cells
from swarmcast.sim.costs import CostWeights

BreakingRule = Literal["absolute", "vs_ideal"]


@dataclasses.dataclass(frozen=True)
class Point:
    """One cell of the frontier (see the module docstring)."""

    method: str
    axis: str
    sweep: str
    label: str
    bits_per_second: float
    control: bool
    total: stats.Interval
    collision_rate: stats.Interval
    min_distance_e: float  # worst over every episode (m, E-norm)
    failed: str  # why the cell failed, or ""
    safe: bool
    safe_vs_ideal: bool = False  # safe on every scenario the ideal-channel control flies safely


def breaking_point(cells: Iterable[tuple[float, bool]]) -> float | None:
    """The least bits/s ``b`` of ``(bits/s, safe)`` pairs such that every pair with bits/s ≥ ``b`` is
    safe; None when the highest pair is unsafe or there is none (module docstring)."""
    pairs = sorted(cells, key=lambda p: p[0])
    point = None
    for b in sorted({b for b, _ in pairs}, reverse=True):
        if not all(safe for bb, safe in pairs if bb == b):
            break
        point = b
    return point


def method_of(cell: Cell) -> str:
    return cell.tags.get("method") or cell.tags.get("row") or cell.label


def _unsafe_scenarios(cell: Cell, r_min: float) -> set[int] | None:
    """Scenario seeds on which ``cell`` collided or came closer than ``r_min`` (any training seed);
    None without per-episode records."""
    collisions, distances = cell.samples("collisions"), cell.samples("min_distance_e")
    if not collisions or not distances:
        return None
    out = {s for per in collisions.values() for s, v in per.items() if v > 0}
    return out | {s for per in distances.values() for s, v in per.items() if not v >= r_min}


def ideal_unsafe_scenarios(sweeps: Mapping[str, Mapping[str, Cell]], r_min: float) -> set[int] | None:
    """The test scenarios the ideal-channel control (every sweep's reference control cell) does not fly
    safely; None when no sweep has such a cell with per-episode records."""
    found = [u for cells in sweeps.values() for c in cells.values() if c.is_control and c.is_reference
             and (u := _unsafe_scenarios(c, r_min)) is not None]
    return set().union(*found) if found else None


def _point(sweep: str, cell: Cell, r_min: float, ideal_unsafe: set[int] | None = None) -> Point | None:
    try:
        bits = float(cell.tags["bits_per_second"])
    except (KeyError, ValueError):
        return None
    failed = cell.failure()
    totals, collisions, distances = cell.samples("total"), cell.samples("collisions"), cell.samples("min_distance_e")
    unsafe = _unsafe_scenarios(cell, r_min)
    if totals and collisions and distances:
        total, rate = stats.mean_interval(totals), stats.rate(collisions)
        worst = min(v for per in distances.values() for v in per.values())
        hits = sum(v > 0 for per in collisions.values() for v in per.values())
    else:  # older records: the summaries only (the interval over seeds is not drawn)
        values = [m.get("cost/total", math.nan) for m in cell.runs]
        mean = sum(values) / len(values) if values else math.nan
        total = stats.Interval(mean, math.nan, math.nan, "none", len(values))
        rate = stats.Interval(math.nan, math.nan, math.nan, "none")
        worst = min((m.get("distance/min_distance_e_worst", math.nan) for m in cell.runs), default=math.nan)
        hits = sum(m.get("safety/collisions", math.nan) for m in cell.runs)
    safe = not failed and hits == 0 and worst >= r_min  # nan compares False: unknown is not safe
    if ideal_unsafe is None or unsafe is None:
        beside = bool(safe)
    else:
        beside = not failed and not (unsafe - ideal_unsafe)
    return Point(method_of(cell), cell.tags.get("axis", "?"), sweep, cell.label, bits, cell.is_control, total, rate,
                 worst, failed, bool(safe), bool(beside))


def frontier(sweeps: Mapping[str, Mapping[str, Cell]], r_min: float | None = None,
             ideal_unsafe: set[int] | None = None) -> tuple[dict[str, list[Point]], list[str]]:
    """``({method: its points by bits/s}, [cells not placed])`` from ``{sweep: collect_cells(...)}``;
    ``r_min`` (m, E-norm) defaults to the paper's safety radius; ``ideal_unsafe``: the caller's
    :func:`ideal_unsafe_scenarios` of ``sweeps`` (derived here when None)."""
    r = CostWeights().r_min if r_min is None else r_min
    ideal_unsafe = ideal_unsafe_scenarios(sweeps, r) if ideal_unsafe is None else ideal_unsafe
    methods: dict[str, list[Point]] = {}
    unplaced = []
    for sweep, cells in sweeps.items():
        for cell in cells.values():
            point = _point(sweep, cell, r, ideal_unsafe)
            if point is None:
                unplaced.append(f"{sweep}/{cell.label}")
                continue
            methods.setdefault(point.method, []).append(point)
    return {m: sorted(p, key=lambda q: (q.bits_per_second, q.axis)) for m, p in methods.items()}, unplaced


def breaking_points(points: Mapping[str, list[Point]], rule: BreakingRule = "absolute"
                    ) -> dict[str, dict[str, float | None]]:
    """``{method: {"all": b, <axis>: b, …}}`` by :func:`breaking_point` over all of a method's cells and
    over each axis's; ``rule``: ``absolute`` (every scenario safe) or ``vs_ideal`` (every scenario
    the ideal-channel control flies safely), module docstring."""
    def safe(p: Point) -> bool:
        return p.safe if rule == "absolute" else p.safe_vs_ideal

    out: dict[str, dict[str, float | None]] = {}
    for method, pts in points.items():
        row: dict[str, float | None] = {"all": breaking_point((p.bits_per_second, safe(p)) for p in pts)}
        for axis in dict.fromkeys(p.axis for p in pts):
            row[axis] = breaking_point((p.bits_per_second, safe(p)) for p in pts if p.axis == axis)
        out[method] = row
    return out


def _bits(b: float | None) -> str:
    return "never" if b is None else f"{b:g}"


def _breaking_table(points: Mapping[str, list[Point]], rule: BreakingRule) -> list[str]:
    bp = breaking_points(points, rule)
    axes = list(dict.fromkeys(a for row in bp.values() for a in row if a != "all"))
    lines = ["| method | control | all axes | " + " | ".join(axes) + " |", "|" + "---|" * (3 + len(axes))]
    for method, row in bp.items():
        control = "yes" if any(p.control for p in points[method]) else ""
        lines.append(f"| {method} | {control} | {_bits(row['all'])} | "
                     + " | ".join(_bits(row[a]) if a in row else "–" for a in axes) + " |")
    return lines


def frontier_markdown(points: Mapping[str, list[Point]], unplaced: list[str], r_min: float,
                      ideal_unsafe: set[int] | None = None) -> str:
    """The breaking-point tables (both rules), then every frontier value (failed cells marked, never
    dropped)."""
    lines = [f"**Breaking points** — the least bits/s per link from which every cell is safe (no collision and a "
             f"minimum E-distance ≥ r_min = {r_min} m on every test scenario); never: the highest is unsafe", "",
             *_breaking_table(points, "absolute")]
    if ideal_unsafe is not None:
        left_out = ", ".join(str(s) for s in sorted(ideal_unsafe)) or "none"
        lines += ["", "**Breaking points beside the ideal channel** — the same, on the test scenarios the "
                  f"ideal-channel control flies safely (left out: the scenarios it does not, {left_out})", "",
                  *_breaking_table(points, "vs_ideal")]
    lines += ["", "**Frontier** — total cost (1e5, mean ± half the 95 % interval) and episodes with a collision "
              "(Wilson 95 %) per cell", "",
              "| method | axis | cell | bits/s per link | total | collision episodes | worst min E-distance | status |",
              "|---|---|---|---|---|---|---|---|"]
    for method, pts in points.items():
        for p in pts:
            r = p.collision_rate
            rate = "–" if math.isnan(r.mean) else f"{100 * r.mean:.0f} % [{100 * r.low:.0f}, {100 * r.high:.0f}]"
            beside = ", safe beside ideal" if p.safe_vs_ideal else ""
            status = f"failed: {p.failed}" if p.failed else ("safe" if p.safe else "unsafe" + beside)
            lines.append(f"| {method} | {p.axis} | {p.sweep}/{p.label} | {p.bits_per_second:g} | {p.total.pm(3)} | "
                         f"{rate} | {p.min_distance_e:.3f} | {status} |")
    if unplaced:
        lines += ["", "Not placed (no bits_per_second tag): " + ", ".join(unplaced)]
    return "\n".join(lines) + "\n"


def figure_series(points: Mapping[str, list[Point]]) -> dict[str, dict[str, object]]:
    """The plain arrays :func:`~swarmcast.sim.plotting.frontier_figure` draws: one line per method and
    bandwidth axis (``"<method> (<axis>)"``, cells in bits/s order). An axis whose cells all send the
    same bits/s (loss, bursts, delay: they lose or delay messages, not bits) has no line; its cells
    are in the table."""
    by_line: dict[str, list[Point]] = {}
    for method, pts in points.items():
        axes = dict.fromkeys(p.axis for p in pts)
        for axis in axes:
            mine = sorted((p for p in pts if p.axis == axis), key=lambda p: p.bits_per_second)
            if len({p.bits_per_second for p in mine}) > 1:
                by_line[f"{method} ({axis})" if len(axes) > 1 else method] = mine
    out: dict[str, dict[str, object]] = {}
    for method, pts in by_line.items():
        out[method] = {"bits": [p.bits_per_second for p in pts], "control": any(p.control for p in pts),
                       "failed": [bool(p.failed) for p in pts],
                       **{f"total{s}": [getattr(p.total, k) for p in pts] for s, k in (("", "mean"), ("_low", "low"),
                                                                                      ("_high", "high"))},
                       **{f"rate{s}": [getattr(p.collision_rate, k) for p in pts]
                          for s, k in (("", "mean"), ("_low", "low"), ("_high", "high"))}}
    return out


def write_frontier(runs_dir: str | Path, preset: str | None, sweeps: list[str], out_dir: str | Path,
                   r_min: float | None = None) -> list[Path]:
    """``frontier.png`` and ``frontier.md`` (breaking points and frontier values) of ``sweeps``'
    latest records for ``preset``, written to ``out_dir``; returns their paths (empty when no sweep
    has a finished record). Log them with :func:`~swarmcast.core.tracking.save_figure` / a run's
    ``log_artifact``."""
    from swarmcast.sim.plotting import frontier_figure

    found = {s: cells for s in sweeps if (cells := collect_cells(runs_dir, preset, s))}
    if not found:
        return []
    r = CostWeights().r_min if r_min is None else r_min
    ideal_unsafe = ideal_unsafe_scenarios(found, r)
    points, unplaced = frontier(found, r, ideal_unsafe)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    text = frontier_markdown(points, unplaced, r, ideal_unsafe)
    md = atomic_write_text(out / "frontier.md", text)
    fig = frontier_figure(figure_series(points), f"{preset or 'all presets'}")
    png = atomic_save_figure(fig, out / "frontier.png", dpi=120, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return [Path(png), Path(md)]
