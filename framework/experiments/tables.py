"""``swarmcast tables``: the paper's Tables I–X rebuilt from the sweeps' records, with the paper's
numbers beside ours and every total cost as a ratio to the oracle on the same seeds; any other sweep
as a table of its own (``--sweep NAME``).

Cells come from the sweep records (``<output_dir>/<sweep>/record*.json``, indexed in
``<runs_dir>/sweeps.jsonl``): the latest finished run per (preset, sweep, training seed), whichever
tracker logged it; the output starts with one ``Read for <sweep>:`` line per training seed naming
the record file, when it finished, the commit and the code fingerprint that wrote it. With several
training seeds, cells show ``mean ± std`` over seeds and the ``seeds`` column says how many. The
reference (oracle) of a sweep is its cell marked ``reference: true``, else Table I's.

Example:
    >>> from swarmcast.experiments.tables import format_value
    >>> format_value([1.0, 3.0])
    '2.000 ± 1.414'
"""

from __future__ import annotations

import dataclasses
import functools
import math
import statistics
from pathlib import Path
from typing import Any, Literal

from swarmcast.core.files import atomic_write_text
from swarmcast.experiments import stats
from swarmcast.experiments.paper import (
    COSTS,
    ORDERINGS,
    SAFETY,
    SWEEPS,
    TABLE_I,
    TABLE_II,
    Comparison,
    paper_reference_total,
)
from swarmcast.experiments.records import load_records, refuse_if_damaged, unreadable_notes

Format = Literal["markdown", "latex"]
Verdict = Literal["agrees", "disagrees", "inconclusive", "not measured"]
REGIMES: dict[tuple[str, str], list[str]] = {}  # (preset, sweep) -> the regimes its runs were simulated in
READ: dict[tuple[str, str], list[dict[str, str]]] = {}  # (preset, sweep) -> the records its cells came from
REFERENCE = "_reference"  # 1.0 in the metrics of a sweep's reference cell (``reference: true``: the oracle)


def format_value(values: list[float], digits: int = 3) -> str:
    values = [v for v in values if v is not None and not math.isnan(v)]
    if not values:
        return "–"
    if len(values) == 1:
        return f"{values[0]:.{digits}f}"
    return f"{statistics.mean(values):.{digits}f} ± {statistics.stdev(values):.{digits}f}"


def latest_records(runs_dir: str | Path, preset: str | None, sweep: str) -> dict[int, dict[str, Any]]:
    """``{training seed: its latest finished record of sweep}`` (later index lines supersede earlier)."""
    latest: dict[int, dict[str, Any]] = {}
    for record in load_records(runs_dir):
        if record.get("sweep") == sweep and (preset is None or record.get("preset") == preset):
            latest[int(record.get("train_seed", 0))] = record
    return latest


def other_sweeps(runs_dir: str | Path, preset: str | None) -> list[str]:
    """Names of the finished sweeps of ``preset`` in the record index, in first-finished order."""
    return list(dict.fromkeys(r["sweep"] for r in load_records(runs_dir)
                              if "sweep" in r and (preset is None or r.get("preset") == preset)))


def collect(runs_dir: str | Path, preset: str | None, sweep: str) -> dict[str, list[dict[str, float]]]:
    """``{cell label: [metrics of each training seed's latest run]}`` in cell order (empty if never run),
    from the sweep records (whichever tracker logged the runs; only finished sweeps have a record)."""
    latest = latest_records(runs_dir, preset, sweep)
    READ[(preset or "", sweep)] = [read_entry(seed, latest[seed]) for seed in sorted(latest)]
    REGIMES[(preset or "", sweep)] = sorted({r.get("tags", {}).get("regime", "") for r in latest.values()} - {""})
    cells: dict[str, list[dict[str, float]]] = {}
    for seed in sorted(latest):
        for cell in latest[seed]["cells"]:
            metrics = {k: float(v) for k, v in cell["metrics"].items() if isinstance(v, int | float)}
            metrics[REFERENCE] = 1.0 if cell.get("reference") else 0.0
            cells.setdefault(cell["label"], []).append(metrics)
    return cells


#: Per-episode metrics in units of 1e5 (as the tables print them); the rest are read as stored.
COST_KEYS = ("migration", "effort", "safe_agent", "safe_obstacle", "cohesion", "total", "cohesion_after_15")


@dataclasses.dataclass
class Cell:
    """One cell of a sweep over its training seeds: ``tags`` (of the first seed's record), ``runs``
    (each seed's summary metrics) and ``episodes`` (``{metric: {seed: {scenario: value}}}``, None when
    a seed's episode files cannot be found; costs in 1e5, plus ``qp_failures``, ``fallbacks``, ``ade``)."""

    label: str
    tags: dict[str, str]
    runs: list[dict[str, float]]
    episodes: dict[str, stats.Samples] | None

    def samples(self, metric: str) -> stats.Samples | None:
        return None if self.episodes is None else self.episodes.get(metric)

    @property
    def is_control(self) -> bool:
        return str(self.tags.get("control", "")).lower() == "true"

    @property
    def is_reference(self) -> bool:
        return bool(self.runs and self.runs[0].get(REFERENCE))

    def failure(self) -> str:
        """Why the cell failed (QP failures, a non-finite total), or ``""``."""
        why = []
        if self.episodes is not None:
            qp = sum(v for per in self.episodes.get("qp_failures", {}).values() for v in per.values())
            nan = sum(not math.isfinite(v) for per in self.episodes.get("total", {}).values() for v in per.values())
        else:
            qp = sum(m.get("qp/failures", 0.0) for m in self.runs)
            nan = sum(not math.isfinite(m.get("cost/total", math.nan)) for m in self.runs)
        if qp:
            why.append(f"{qp:.0f} QP failures")
        if nan:
            why.append(f"{nan} non-finite totals")
        return ", ".join(why)


def cell_folder(record: dict[str, Any], cell: dict[str, Any]) -> Path | None:
    """Where a record's cell wrote its episodes: its ``output_dir`` when the record names it, else
    ``<record's output_dir>/cells/<cell hash[:16]>`` (how :func:`~swarmcast.experiments.sweeps.run_sweep`
    places it: the record is ``<output_dir>/<sweep>/record*.json``)."""
    tags = cell.get("tags") or {}
    if cell.get("output_dir") or tags.get("output_dir"):
        return Path(cell.get("output_dir") or tags["output_dir"])
    if not tags.get("cell_hash") or not record.get("_path"):
        return None
    return Path(record["_path"]).parent.parent / "cells" / str(tags["cell_hash"])[:16]


@functools.lru_cache(maxsize=65536)
def _episode(path: str, mtime: float) -> dict[str, float]:
    import torch

    record = torch.load(path, map_location="cpu", weights_only=True)
    out = {k: float(v) / (1e5 if k in COST_KEYS else 1.0) for k, v in record["metrics"].items() if v.dim() == 0}
    out["qp_failures"] = float(record.get("qp_failures", 0))
    out["fallbacks"] = float(record.get("fallbacks", 0))
    count = float(record.get("error_count", 0.0))
    out["ade"] = float(record["error_sum"].mean()) / count if count > 0 and "error_sum" in record else math.nan
    return out


def episode_values(folder: Path, scenarios: list[int] | None = None) -> dict[int, dict[str, float]] | None:
    """``{scenario seed: {metric: value}}`` of a cell's episode files (the ``scenarios`` listed, else
    every file); None when the folder is missing or a listed scenario has no readable file."""
    found = {int(p.stem): p for p in (folder / "episodes").glob("*.pt") if p.stem.isdigit()}
    wanted = sorted(found) if scenarios is None else scenarios
    if not wanted or any(s not in found for s in wanted):
        return None
    try:
        return {s: _episode(str(found[s]), found[s].stat().st_mtime) for s in wanted}
    except Exception:  # a damaged file: the table falls back to the summaries (the cell reruns it)
        return None


def _scenario_list(cell: dict[str, Any]) -> list[int] | None:
    listed = cell.get("scenario_seeds") or (cell.get("tags") or {}).get("scenario_seeds")
    if not listed:
        return None
    return [int(s) for s in (listed.split(",") if isinstance(listed, str) else listed)]


def collect_cells(runs_dir: str | Path, preset: str | None, sweep: str) -> dict[str, Cell]:
    """Every cell of ``sweep`` over its training seeds' latest records, with its episodes (a cell
    lists ``scenario_seeds`` to pin them; else every episode file in its folder is read)."""
    latest = latest_records(runs_dir, preset, sweep)
    cells: dict[str, Cell] = {}
    for seed in sorted(latest):
        for entry in latest[seed]["cells"]:
            label = entry["label"]
            metrics = {k: float(v) for k, v in entry["metrics"].items() if isinstance(v, int | float)}
            metrics[REFERENCE] = 1.0 if entry.get("reference") else 0.0
            tags = {k: str(v) for k, v in (entry.get("tags") or {}).items()}
            cell = cells.setdefault(label, Cell(label, tags, [], {}))
            cell.runs.append(metrics)
            folder = cell_folder(latest[seed], entry)
            values = episode_values(folder, _scenario_list(entry)) if folder is not None else None
            if values is None or cell.episodes is None:
                cell.episodes = None
                continue
            for scenario, per in values.items():
                for metric, value in per.items():
                    cell.episodes.setdefault(metric, {}).setdefault(seed, {})[scenario] = value
    return cells


def control_for(label: str, cells: dict[str, Cell]) -> str | None:
    """The cell a learned row is paired with: its ``control_of`` tag; else the sweep's one control
    row (``control: true``), or among several the one with the same ``channel`` tag; else, with no
    control row at all, the reference cell (the oracle). None for a control or the reference itself.

    >>> cells = {"oracle": Cell("oracle", {"control": "true"}, [], None), "VAE": Cell("VAE", {}, [], None)}
    >>> control_for("VAE", cells), control_for("oracle", cells)
    ('oracle', None)
    """
    cell = cells[label]
    if cell.is_control or cell.is_reference:
        return None
    named = cell.tags.get("control_of")
    if named:
        return named if named in cells else None
    controls = [c for c in cells.values() if c.is_control]
    if len(controls) > 1:
        controls = [c for c in controls if c.tags.get("channel") == cell.tags.get("channel")]
    if len(controls) == 1:
        return controls[0].label
    if controls:
        return None
    return next((c.label for c in cells.values() if c.is_reference), None)


def read_entry(seed: int, record: dict[str, Any]) -> dict[str, str]:
    """Which run a table's cells came from: the record file, when it finished, the commit (with
    ``-dirty`` if the work tree had changes) and the code fingerprint of the code that wrote it."""
    tags = record.get("tags") or {}
    return {"seed": str(seed), "record": str(record.get("_path", "?")),
            "finished": str(record.get("finished", "?")),
            "commit": str(tags.get("commit") or tags.get("git_sha") or "unknown"),
            "code": str(tags.get("code", "unknown"))}


def read_lines(preset: str | None, sweeps: list[str]) -> list[str]:
    """One ``Read for <sweep>:`` line per training seed of every sweep tabulated.

    >>> READ[("demo", "table1")] = [{"seed": "0", "record": "t1/record.json", "finished": "2026-01-01",
    ...                              "commit": "abc1234", "code": "0123abcd"}]
    >>> read_lines("demo", ["table1"])[0]
    'Read for table1: seed 0 t1/record.json (finished 2026-01-01, commit abc1234, code 0123abcd)'
    """
    lines = []
    for sweep in sweeps:
        for entry in READ.get((preset or "", sweep), []):
            lines.append(f"Read for {sweep}: seed {entry['seed']} {entry['record']} (finished {entry['finished']}, "
                         f"commit {entry['commit']}, code {entry['code']})")
    return lines


INTERVAL_HEADER = ["cohesion from step 15", "collision episodes [95 % Wilson]", "Δ total vs control [95 %]"]
INTERVAL_CAPTION = ("; with episodes, values are mean ± half the 95 % interval: a two-stage bootstrap over training "
                    "seeds then scenarios with several seeds, a t interval over scenarios with one (else mean ± std "
                    "over seeds); collision episodes: episodes with ≥ 1 collision, Wilson 95 %; Δ: the paired "
                    "difference from the control row on the same scenarios, mean [95 % interval]")


def value(cell: Cell | None, metric: str, runs: list[dict[str, float]], summary_key: str, digits: int = 3) -> str:
    """``mean ± half the 95 % interval`` over the cell's episodes (:mod:`~swarmcast.experiments.stats`),
    or, without episodes, :func:`format_value` of the seeds' summaries."""
    samples = cell.samples(metric) if cell is not None else None
    if samples:
        return stats.mean_interval(samples).pm(digits)
    return format_value([m.get(summary_key, math.nan) for m in runs], digits)


def collision_rate(cell: Cell | None) -> str:
    """``k/n = p % [low, high] %``: episodes with at least one collision (Wilson), or ``–``."""
    samples = cell.samples("collisions") if cell is not None else None
    if not samples:
        return "–"
    iv = stats.rate(samples)
    k = round(iv.mean * iv.scenarios)
    return f"{k}/{iv.scenarios} = {100 * iv.mean:.0f} % [{100 * iv.low:.0f}, {100 * iv.high:.0f}]"


def paired_text(label: str, info: dict[str, Cell], metric: str = "total", notes: list[str] | None = None,
                digits: int = 3) -> str:
    """The row's paired difference from its control (:func:`control_for`) as ``Δ [low, high] vs control``;
    a pairing that fails (a scenario on one side only) is ``–`` with the reason added to ``notes``."""
    control = control_for(label, info)
    if control is None:
        return "–"
    a, b = info[label].samples(metric), info[control].samples(metric)
    if not a or not b:
        return "–"
    try:
        iv = stats.paired_difference(a, b, label, control)
    except ValueError as err:
        if notes is not None:
            notes.append(f"Δ {label} vs {control}: {err}")
        return "–"
    return f"{iv.bracket(digits, signed=True)} vs {control}"


def interval_columns(label: str, runs: list[dict[str, float]], info: dict[str, Cell] | None,
                     notes: list[str] | None = None) -> list[str]:
    """The three columns of :data:`INTERVAL_HEADER` for one row."""
    cell = (info or {}).get(label)
    return [value(cell, "cohesion_after_15", runs, "cost/cohesion_after_15"), collision_rate(cell),
            paired_text(label, info, notes=notes) if cell is not None and info else "–"]


def failed_mark(label: str, info: dict[str, Cell] | None) -> str:
    """`` (failed: …)`` after a row label whose cell failed (QP failures, non-finite totals)."""
    cell = (info or {}).get(label)
    why = cell.failure() if cell is not None else ""
    return f" (failed: {why})" if why else ""


def custom_table(sweep: str, cells: dict[str, list[dict[str, float]]], fmt: Format = "markdown",
                 info: dict[str, Cell] | None = None) -> str:
    """Any sweep's table (no paper numbers): the five costs, total and its ratio to the reference cell,
    safety, success and the closed-loop prediction error, then :data:`INTERVAL_HEADER` (from the
    episodes in ``info``, :func:`collect_cells`)."""
    reference = _oracle_total(cells, None)
    header = ["cell", "seeds", *COSTS, "total / reference", "min agent–agent", "min agent–obstacle", "collisions",
              "success", "prediction ADE", *INTERVAL_HEADER]
    rows, notes = [], []
    for label, runs in cells.items():
        cell = (info or {}).get(label)
        row = [label + failed_mark(label, info), str(len(runs))]
        row += [value(cell, c, runs, f"cost/{c}") for c in COSTS]
        row.append(format_value([m["cost/total"] / reference for m in runs], 2) if reference else "–")
        row += [format_value([m.get(f"distance/{k}", math.nan) for m in runs]) for k in
                ("min_distance", "min_obstacle_distance")]
        row += [format_value([m.get("safety/collisions", math.nan) for m in runs], 0),
                format_value([100 * m.get("episode/success_rate", math.nan) for m in runs], 0) + " %",
                format_value([m.get("pred/ade", math.nan) for m in runs])]
        rows.append(row + interval_columns(label, runs, info, notes))
    return _with_notes(_table(header, rows, fmt, f"Sweep {sweep} (costs in units of 1e5{INTERVAL_CAPTION})"),
                       notes, fmt, info)


def _with_notes(table: str, notes: list[str], fmt: Format, info: dict[str, Cell] | None = None) -> str:
    """The table, then its notes; a table whose cells flew different controllers (``controller`` tags)
    says which flew where."""
    flown: dict[str, list[str]] = {}
    for label, cell in (info or {}).items():
        flown.setdefault(cell.tags.get("controller") or "the dataset's", []).append(label)
    if len(flown) > 1:
        notes = [*notes, "Controllers: " + "; ".join(f"{name} in {', '.join(cells)}" for name, cells in flown.items())]
    prefix = "% " if fmt == "latex" else ""
    return "\n".join([table, *(f"{prefix}{line}" for line in notes)])


def sweep_table(runs_dir: str | Path, sweep: str, preset: str | None = None, fmt: Format = "markdown") -> str:
    """The table of one sweep by name (a paper sweep is formatted as the paper's table)."""
    cells = collect(runs_dir, preset, sweep)
    if not cells:
        refuse_if_damaged(runs_dir, preset, [sweep], f"sweep {sweep!r} in {runs_dir}/sweeps.jsonl")
        return f"no finished run of sweep {sweep!r} in {runs_dir}/sweeps.jsonl; run `swarmcast sweep` first"
    if sweep in SWEEPS and preset is not None:
        return build_tables(runs_dir, preset, fmt=fmt, only=(sweep,))
    read = read_lines(preset, [sweep]) + unreadable_notes(runs_dir, preset, [sweep])
    table = custom_table(sweep, cells, fmt, collect_cells(runs_dir, preset, sweep))
    return "\n".join([*(read if fmt == "markdown" else [f"% {line}" for line in read]), "", table])


def _table(header: list[str], rows: list[list[str]], fmt: Format, caption: str) -> str:
    if fmt == "latex":
        spec = "l" + "r" * (len(header) - 1)
        lines = [f"% {caption}", f"\\begin{{tabular}}{{{spec}}}", "\\hline",
                 " & ".join(header) + " \\\\", "\\hline"]
        lines += [" & ".join(r).replace("±", "$\\pm$").replace("%", "\\%") + " \\\\" for r in rows]
        return "\n".join([*lines, "\\hline", "\\end{tabular}"])
    lines = [f"**{caption}**", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])


def reference_cell(cells: dict[str, list[dict[str, float]]]) -> str | None:
    """The label of the cell marked ``reference: true`` (the oracle), if any."""
    return next((label for label, runs in cells.items() if runs and runs[0].get(REFERENCE)), None)


def _oracle_total(cells: dict[str, list[dict[str, float]]], fallback: list[dict[str, float]] | None) -> float | None:
    label = reference_cell(cells)
    if label is not None:
        return statistics.mean(m["cost/total"] for m in cells[label])
    if fallback:
        return statistics.mean(m["cost/total"] for m in fallback)
    return None


def cost_table(sweep: str, cells: dict[str, list[dict[str, float]]], fmt: Format = "markdown",
               oracle: list[dict[str, float]] | None = None, info: dict[str, Cell] | None = None) -> str:
    """Costs (1e5) per cell with the paper's total beside ours and the ratio to the oracle, then
    :data:`INTERVAL_HEADER` (from the episodes in ``info``, :func:`collect_cells`)."""
    number, title, paper_costs, _ = SWEEPS[sweep]
    reference = _oracle_total(cells, oracle)
    paper_ref = paper_reference_total(sweep)
    header = ["cell", "seeds", "safe-agent", "safe-obs", "migration", "effort", "cohesion", "total", "total / oracle",
              "paper total", "paper / DMPC", "collisions", "success", *INTERVAL_HEADER]
    rows, notes = [], []
    for label, runs in cells.items():
        cell = (info or {}).get(label)
        row = [label + failed_mark(label, info), str(len(runs))] + [value(cell, c, runs, f"cost/{c}") for c in COSTS]
        ratio = [m["cost/total"] / reference for m in runs] if reference else []
        paper = paper_costs.get(label, {}).get("total")
        row += [format_value(ratio, 2), f"{paper:.2f}" if paper is not None else "–",
                f"{paper / paper_ref:.2f}" if paper is not None else "–",
                format_value([m.get("safety/collisions", math.nan) for m in runs], 0),
                format_value([100 * m.get("episode/success_rate", math.nan) for m in runs], 0) + " %"]
        rows.append(row + interval_columns(label, runs, info, notes))
    return _with_notes(_table(header, rows, fmt, f"Table {number.split('/')[0]} — {title}: control performance "
                              f"(costs in units of 1e5; ours beside the paper's{INTERVAL_CAPTION})"), notes, fmt, info)


def accounting_table(cells: dict[str, list[dict[str, float]]], fmt: Format = "markdown") -> str:
    """Table I's costs under each accounting (docs/dmpc.md §5), beside the paper's migration, effort and
    cohesion: incurred per step (the headline), planned over the QP's 16-sample horizon, and two more
    effort accountings (the drone's own acceleration; the executed reference sampled every 0.01 s)."""

    header = ["cell", "migration inc. / planned (paper)", "effort inc. / drone / 0.01 s / planned (paper)",
              "cohesion inc. / planned (paper)", "safe-agent inc. / planned", "total inc. / planned (paper)"]

    def v(runs: list[dict[str, float]], name: str) -> str:
        return format_value([m.get(f"cost/{name}", math.nan) for m in runs])

    rows = []
    for label, runs in cells.items():
        paper = TABLE_I.get(label, {})

        def pp(name: str, paper: dict[str, float] = paper) -> str:
            return f" ({paper[name]:.3g})" if name in paper else ""

        rows.append([label, f"{v(runs, 'migration')} / {v(runs, 'planned_migration')}{pp('migration')}",
                     f"{v(runs, 'effort')} / {v(runs, 'effort_drone')} / {v(runs, 'effort_fine')} / "
                     f"{v(runs, 'planned_effort')}{pp('effort')}",
                     f"{v(runs, 'cohesion')} / {v(runs, 'planned_cohesion')}{pp('cohesion')}",
                     f"{v(runs, 'safe_agent')} / {v(runs, 'planned_safe_agent')}",
                     f"{v(runs, 'total')} / {v(runs, 'planned_total')}{pp('total')}"])
    return _table(header, rows, fmt, "Table I (accountings) — the costs (1e5) incurred per step and planned over "
                  "the QP horizon; effort also as the drone's acceleration and at a 0.01 s rate (paper in brackets)")


def safety_table(sweep: str, cells: dict[str, list[dict[str, float]]], fmt: Format = "markdown") -> str:
    """Min/avg/max agent–agent and min agent–obstacle distance per cell, ours (paper)."""
    number, title, _, paper_safety = SWEEPS[sweep]
    header = ["cell", "min agent–agent", "avg agent–agent", "max agent–agent", "min agent–obstacle"]
    rows = []
    for label, runs in cells.items():
        row = [label]
        for key in SAFETY:
            ours = format_value([m.get(f"distance/{key}", math.nan) for m in runs])
            paper = paper_safety.get(label, {}).get(key)
            row.append(f"{ours} ({paper:.2f})" if paper is not None else ours)
        rows.append(row)
    table_no = number.split("/")[-1] if "/" in number else number
    return _table(header, rows, fmt, f"Table {table_no} — {title}: safety performance (m; paper in brackets)")


def error_table(cells: dict[str, list[dict[str, float]]], fmt: Format = "markdown") -> str:
    """Table II: closed-loop prediction error per horizon step, ours (paper)."""
    labels = [label for label in cells if label != reference_cell(cells)]
    header = ["step", *labels]
    rows = []
    for h in range(1, 17):
        row = [str(h)]
        for label in labels:
            ours = format_value([m.get(f"pred/error_step_{h}", math.nan) for m in cells[label]], 2)
            paper = TABLE_II.get(label)
            row.append(f"{ours} ({paper[h - 1]:.2f})" if paper else ours)
        rows.append(row)
    return _table(header, rows, fmt, "Table II — Trajectory prediction error (m, mean Euclidean, against the plans "
                  "the neighbours computed in the same closed loop; paper in brackets)")


def judge(comparison: Comparison, infos: dict[str, dict[str, Cell]]) -> tuple[Verdict, str]:
    """One comparison of a paper ordering: ``agrees`` when the paired interval of ``better − worse``
    lies below zero, ``disagrees`` above zero, ``inconclusive`` when it contains zero, ``not measured``
    when a side has no episodes; with the text ``better − worse = Δ [low, high]``."""
    sweep, better, worse, metric = comparison
    sides = []
    for label in (better, worse):
        where, name = label.split(":", 1) if ":" in label and label.split(":", 1)[0] in SWEEPS else (sweep, label)
        cell = infos.get(where, {}).get(name)
        sides.append(cell.samples(metric) if cell is not None else None)
    text = f"{sweep}: {better} − {worse} ({metric})"
    if not sides[0] or not sides[1]:
        return "not measured", f"{text}: not measured"
    try:
        iv = stats.paired_difference(sides[0], sides[1], better, worse)
    except ValueError as err:
        return "not measured", f"{text}: {err}"
    verdict: Verdict = "agrees" if iv.sign() < 0 else "disagrees" if iv.sign() > 0 else "inconclusive"
    return verdict, f"{text} = {iv.bracket(3, signed=True)}"


def mark_orderings(infos: dict[str, dict[str, Cell]]) -> list[tuple[int, str, Verdict, list[str]]]:
    """The paper's orderings (:data:`~swarmcast.experiments.paper.ORDERINGS`) re-marked from the
    episodes of ``{sweep: collect_cells(...)}``: ``(number, claim, verdict, one text per comparison)``.
    An ordering agrees only when every comparison's paired interval excludes zero in the paper's
    direction; it disagrees when any excludes zero the other way; it is not measured when none was
    measured, else inconclusive."""
    out = []
    for number, (claim, comparisons) in ORDERINGS.items():
        judged = [judge(c, infos) for c in comparisons]
        verdicts = {v for v, _ in judged}
        verdict: Verdict = ("disagrees" if "disagrees" in verdicts else "not measured" if verdicts == {"not measured"}
                            else "agrees" if verdicts == {"agrees"} else "inconclusive")
        out.append((number, claim, verdict, [t for _, t in judged]))
    return out


def orderings_table(infos: dict[str, dict[str, Cell]], fmt: Format = "markdown") -> str | None:
    """The paper's orderings with their verdicts and paired intervals (None when none was measured)."""
    marked = mark_orderings(infos)
    if all(v == "not measured" for _, _, v, _ in marked):
        return None
    rows = [[str(n), claim, verdict, "; ".join(texts)] for n, claim, verdict, texts in marked]
    return _table(["#", "the paper's ordering", "verdict", "paired differences (1e5 or m) [95 %]"], rows, fmt,
                  "The paper's orderings: agrees only when every paired interval excludes zero in the paper's "
                  "direction, disagrees when one excludes it the other way, else inconclusive")


def build_tables(runs_dir: str | Path, preset: str, out_dir: str | Path | None = None,
                 fmt: Format = "markdown", only: tuple[str, ...] | None = None) -> str:
    """All tables of the sweeps found for ``preset`` (or of the sweeps ``only``); also written to
    ``out_dir/tables.{md,tex}``."""
    names = [*SWEEPS, *(name for name in other_sweeps(runs_dir, preset) if name not in SWEEPS)]
    found = {sweep: collect(runs_dir, preset, sweep) for sweep in names if only is None or sweep in only}
    infos = {sweep: collect_cells(runs_dir, preset, sweep) for sweep, cells in found.items() if cells}
    table1 = found["table1"] if "table1" in found else collect(runs_dir, preset, "table1")
    oracle = table1.get(reference_cell(table1) or "", None)
    parts: dict[Format, list[str]] = {"markdown": [], "latex": []}
    for sweep, cells in found.items():
        if not cells:
            continue
        for kind in ("markdown", "latex"):
            if sweep not in SWEEPS:  # a sweep of our own (e.g. the benchmark's axes): no paper table
                parts[kind].append(custom_table(sweep, cells, kind, infos[sweep]))
                continue
            parts[kind].append(cost_table(sweep, cells, kind, oracle, infos[sweep]))
            if sweep == "table1":
                parts[kind].append(accounting_table(cells, kind))
                parts[kind].append(safety_table_i(cells, kind))
                parts[kind].append(error_table(cells, kind))
            else:
                parts[kind].append(safety_table(sweep, cells, kind))
    for kind in ("markdown", "latex"):
        table = orderings_table(infos, kind) if parts[kind] else None
        if table is not None:
            parts[kind].append(table)
    if not parts["markdown"]:
        refuse_if_damaged(runs_dir, preset, list(only) if only else None, f"preset {preset!r}'s sweeps")
        return (f"no finished sweep for preset {preset!r} in {runs_dir}/sweeps.jsonl; run `swarmcast reproduce "
                f"--preset {preset}` (or `swarmcast sweep --config recipes/{preset}/sweeps/table1.yaml`) first")
    read = read_lines(preset, [sweep for sweep, cells in found.items() if cells])
    read += unreadable_notes(runs_dir, preset, list(found))
    parts["markdown"].insert(0, "\n".join(read))
    parts["latex"].insert(0, "\n".join(f"% {line}" for line in read))
    regimes = sorted({r for sweep in found for r in REGIMES.get((preset, sweep), [])})
    if regimes:
        line = f"Preset {preset}; regime: {'; '.join(regimes)}"
        parts["markdown"].insert(0, line)
        parts["latex"].insert(0, f"% {line}")
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out / "tables.md", "\n\n".join(parts["markdown"]) + "\n")
        atomic_write_text(out / "tables.tex", "\n\n".join(parts["latex"]) + "\n")
    return "\n\n".join(parts[fmt])


def safety_table_i(cells: dict[str, list[dict[str, float]]], fmt: Format = "markdown") -> str:
    """Fig. 4 as a table: distances per algorithm (the paper gives them only as a figure)."""
    header = ["algorithm", "min agent–agent", "avg agent–agent", "max agent–agent", "min agent–obstacle",
              "QP failures", "prediction fallbacks", "predictions through an obstacle", "comm neighbours",
              "isolated drone-steps"]
    rows = [[label] + [format_value([m.get(f"distance/{k}", math.nan) for m in runs]) for k in SAFETY]
            + [format_value([m.get("qp/failures", math.nan) for m in runs], 0),
               format_value([m.get("pred/fallbacks", math.nan) for m in runs], 0),
               format_value([m.get("pred/through_obstacle", math.nan) for m in runs], 0),
               format_value([m.get("comm/neighbours", math.nan) for m in runs], 2),
               format_value([m.get("comm/isolated_steps", math.nan) for m in runs], 0)]
            for label, runs in cells.items()]
    return _table(header, rows, fmt, "Table I (safety) — agent–agent and agent–obstacle distances (m), cf. Fig. 4")
