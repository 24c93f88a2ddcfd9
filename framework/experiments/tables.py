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

import json
import math
import statistics
from pathlib import Path
from typing import Any, Literal

from swarmcast.core.files import atomic_write_text
from swarmcast.experiments.paper import COSTS, SAFETY, SWEEPS, TABLE_I, TABLE_II, paper_reference_total

Format = Literal["markdown", "latex"]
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


def load_records(runs_dir: str | Path) -> list[dict[str, Any]]:
    """Every finished sweep record indexed in ``<runs_dir>/sweeps.jsonl`` (latest last; unreadable or
    missing records are skipped)."""

    index = Path(runs_dir) / "sweeps.jsonl"
    if not index.is_file():
        return []
    records = []
    for line in index.read_text().splitlines():
        try:
            entry = json.loads(line)
            record = json.loads(Path(entry["record"]).read_text())
            record["_path"] = str(entry["record"])
            records.append(record)
        except (ValueError, KeyError, OSError):
            continue
    return records


def collect(runs_dir: str | Path, preset: str | None, sweep: str) -> dict[str, list[dict[str, float]]]:
    """``{cell label: [metrics of each training seed's latest run]}`` in cell order (empty if never run),
    from the sweep records (whichever tracker logged the runs; only finished sweeps have a record)."""
    latest: dict[int, dict[str, Any]] = {}
    for record in load_records(runs_dir):
        if record.get("sweep") == sweep and (preset is None or record.get("preset") == preset):
            latest[int(record.get("train_seed", 0))] = record  # later lines supersede earlier ones
    READ[(preset or "", sweep)] = [read_entry(seed, latest[seed]) for seed in sorted(latest)]
    REGIMES[(preset or "", sweep)] = sorted({r.get("tags", {}).get("regime", "") for r in latest.values()} - {""})
    cells: dict[str, list[dict[str, float]]] = {}
    for seed in sorted(latest):
        for cell in latest[seed]["cells"]:
            metrics = {k: float(v) for k, v in cell["metrics"].items() if isinstance(v, int | float)}
            metrics[REFERENCE] = 1.0 if cell.get("reference") else 0.0
            cells.setdefault(cell["label"], []).append(metrics)
    return cells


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


def custom_table(sweep: str, cells: dict[str, list[dict[str, float]]], fmt: Format = "markdown") -> str:
    """Any sweep's table (no paper numbers): the five costs, total and its ratio to the reference cell,
    safety, success and the closed-loop prediction error."""
    reference = _oracle_total(cells, None)
    header = ["cell", "seeds", *COSTS, "total / reference", "min agent–agent", "min agent–obstacle", "collisions",
              "success", "prediction ADE"]
    rows = []
    for label, runs in cells.items():
        row = [label, str(len(runs))] + [format_value([m.get(f"cost/{c}", math.nan) for m in runs]) for c in COSTS]
        row.append(format_value([m["cost/total"] / reference for m in runs], 2) if reference else "–")
        row += [format_value([m.get(f"distance/{k}", math.nan) for m in runs]) for k in
                ("min_distance", "min_obstacle_distance")]
        row += [format_value([m.get("safety/collisions", math.nan) for m in runs], 0),
                format_value([100 * m.get("episode/success_rate", math.nan) for m in runs], 0) + " %",
                format_value([m.get("pred/ade", math.nan) for m in runs])]
        rows.append(row)
    return _table(header, rows, fmt, f"Sweep {sweep} (costs in units of 1e5)")


def sweep_table(runs_dir: str | Path, sweep: str, preset: str | None = None, fmt: Format = "markdown") -> str:
    """The table of one sweep by name (a paper sweep is formatted as the paper's table)."""
    cells = collect(runs_dir, preset, sweep)
    if not cells:
        return f"no finished run of sweep {sweep!r} in {runs_dir}/sweeps.jsonl; run `swarmcast sweep` first"
    if sweep in SWEEPS and preset is not None:
        return build_tables(runs_dir, preset, fmt=fmt, only=(sweep,))
    read = read_lines(preset, [sweep])
    table = custom_table(sweep, cells, fmt)
    return "\n".join([*(read if fmt == "markdown" else [f"% {line}" for line in read]), "", table])


def _table(header: list[str], rows: list[list[str]], fmt: Format, caption: str) -> str:
    if fmt == "latex":
        spec = "l" + "r" * (len(header) - 1)
        lines = [f"% {caption}", f"\\begin{{tabular}}{{{spec}}}", "\\hline",
                 " & ".join(header) + " \\\\", "\\hline"]
        lines += [" & ".join(r).replace("±", "$\\pm$") + " \\\\" for r in rows]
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
               oracle: list[dict[str, float]] | None = None) -> str:
    """Costs (1e5) per cell with the paper's total beside ours and the ratio to the oracle."""
    number, title, paper_costs, _ = SWEEPS[sweep]
    reference = _oracle_total(cells, oracle)
    paper_ref = paper_reference_total(sweep)
    header = ["cell", "seeds", "safe-agent", "safe-obs", "migration", "effort", "cohesion", "total", "total / oracle",
              "paper total", "paper / DMPC", "collisions", "success"]
    rows = []
    for label, runs in cells.items():
        row = [label, str(len(runs))] + [format_value([m.get(f"cost/{c}", math.nan) for m in runs]) for c in COSTS]
        ratio = [m["cost/total"] / reference for m in runs] if reference else []
        paper = paper_costs.get(label, {}).get("total")
        row += [format_value(ratio, 2), f"{paper:.2f}" if paper is not None else "–",
                f"{paper / paper_ref:.2f}" if paper is not None else "–",
                format_value([m.get("safety/collisions", math.nan) for m in runs], 0),
                format_value([100 * m.get("episode/success_rate", math.nan) for m in runs], 0) + " %"]
        rows.append(row)
    return _table(header, rows, fmt, f"Table {number.split('/')[0]} — {title}: control performance "
                  "(costs in units of 1e5; ours beside the paper's)")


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


def build_tables(runs_dir: str | Path, preset: str, out_dir: str | Path | None = None,
                 fmt: Format = "markdown", only: tuple[str, ...] | None = None) -> str:
    """All tables of the sweeps found for ``preset`` (or of the sweeps ``only``); also written to
    ``out_dir/tables.{md,tex}``."""
    found = {sweep: collect(runs_dir, preset, sweep) for sweep in SWEEPS if only is None or sweep in only}
    table1 = found["table1"] if "table1" in found else collect(runs_dir, preset, "table1")
    oracle = table1.get(reference_cell(table1) or "", None)
    parts: dict[Format, list[str]] = {"markdown": [], "latex": []}
    for sweep, cells in found.items():
        if not cells:
            continue
        for kind in ("markdown", "latex"):
            parts[kind].append(cost_table(sweep, cells, kind, oracle))
            if sweep == "table1":
                parts[kind].append(accounting_table(cells, kind))
                parts[kind].append(safety_table_i(cells, kind))
                parts[kind].append(error_table(cells, kind))
            else:
                parts[kind].append(safety_table(sweep, cells, kind))
    if not parts["markdown"]:
        return (f"no finished sweep for preset {preset!r} in {runs_dir}/sweeps.jsonl; run `swarmcast reproduce "
                f"--preset {preset}` (or `swarmcast sweep --config recipes/{preset}/sweeps/table1.yaml`) first")
    read = read_lines(preset, [sweep for sweep, cells in found.items() if cells])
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
