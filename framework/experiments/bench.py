"""``swarmcast bench``: one table of the hot paths timed on the CPU and, with ``--device cuda``, on the
GPU beside it, in the same run.

Rows (``--size full``; ``--size tiny`` in brackets, the CI smoke size):

- **QP forward**: ``solve_soft(backend="condensed")`` on B = 1400 (28) mid-flight DMPC QPs
  (:func:`swarmcast.dmpc.problem.midflight_inputs`; n = 54 variables, 96 hard and 130 soft rows).
- **QP forward + backward**: the same solve with gradients of ``x.sum()`` to ``q`` and ``h``.
- **closed-loop step**: one env step (sensing, channel, oracle prediction, QP build, batched solve,
  dynamics) of S = 50 (2) scenarios of the paper's funnel (6-14 drones each), every QP solved cold.
- **closed-loop step, warm start**: the same with each drone's previous solution carried into its
  next QP (the DMPC controller's ``warm_start``; docs/dmpc.md §8.2); its JSON row also holds the
  fraction of QPs answered by their verified warm start (``warm_accepted``) and the mean interior-point
  iterations per QP (``iterations``) over the timed steps.
- **KKT training step**: one Adam step of a linear correction of noisy neighbour plans, trained
  through the KKT layer (the neighbour's own DMPC QP, solved and differentiated) on B QPs.

Each cell is the fastest of ``rounds`` calls (3; 1 for ``tiny``) after one warm-up call; CUDA times
are taken between ``torch.cuda.synchronize()`` calls. A row that fails on a device (an operation
without a CUDA kernel, out of memory) is reported with its error instead of ending the run. With
``--out FILE`` the numbers are also written as JSON.

Example:
    >>> from swarmcast.experiments.bench import SIZES
    >>> SIZES["tiny"].qp_batch, SIZES["full"].qp_batch, SIZES["full"].scenarios
    (28, 1400, 50)
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import torch

from swarmcast.core import keys
from swarmcast.core.config import ConfigError
from swarmcast.core.files import atomic_write_text
from swarmcast.data.simulate import oracle_rollout
from swarmcast.data.simulate_config import SimulateConfig, split_seeds
from swarmcast.dmpc.kkt import KKTLayer
from swarmcast.dmpc.problem import DMPCConfig, DMPCMatrices, build_dmpc_qp, midflight_inputs
from swarmcast.qp.solve import solve_soft
from swarmcast.sim.scenario import sample_scenarios

Size = Literal["tiny", "full"]
DeviceName = Literal["cpu", "cuda"]


@dataclasses.dataclass(frozen=True)
class BenchSize:
    """``qp_batch`` QPs per solve and KKT step, ``scenarios`` per closed-loop step, ``rounds`` timed calls."""

    qp_batch: int
    scenarios: int
    rounds: int


SIZES: dict[str, BenchSize] = {"tiny": BenchSize(28, 2, 1), "full": BenchSize(1400, 50, 3)}


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def fastest(fn: Callable[[], object], device: torch.device, rounds: int) -> float:
    """Seconds of the fastest of ``rounds`` calls of ``fn`` after one warm-up call."""
    fn()
    _sync(device)
    best = float("inf")
    for _ in range(rounds):
        start = time.perf_counter()
        fn()
        _sync(device)
        best = min(best, time.perf_counter() - start)
    return best


def _to(obj: Any, device: torch.device) -> Any:
    """A dataclass of tensors (``SoftQP``, ``DMPCInputs``) with every tensor field on ``device``."""
    return dataclasses.replace(obj, **{f.name: getattr(obj, f.name).to(device) for f in dataclasses.fields(obj)
                                       if isinstance(getattr(obj, f.name), torch.Tensor)})


def qp_cases(size: BenchSize, device: torch.device) -> dict[str, Callable[[], object]]:
    """The QP forward and forward+backward calls on ``size.qp_batch`` mid-flight DMPC QPs."""

    qp, _ = build_dmpc_qp(midflight_inputs(size.qp_batch), DMPCMatrices.from_config(DMPCConfig()))
    qp = _to(qp, device)

    def forward_backward() -> None:
        q, h = qp.q.clone().requires_grad_(True), qp.h.clone().requires_grad_(True)
        solve_soft(dataclasses.replace(qp, q=q, h=h), backend="condensed").x.sum().backward()

    return {f"QP forward, batch {size.qp_batch}": lambda: solve_soft(qp, backend="condensed"),
            f"QP forward + backward, batch {size.qp_batch}": forward_backward}


def oracle_step(cfg: Any, seeds: list[int], device: torch.device | str = "cpu",
                warm_start: bool | None = None) -> Callable[[], None]:
    """One closed-loop env step (sensing, channel, oracle, QP build, batched solve, dynamics) of the
    scenarios ``seeds`` of a :class:`~swarmcast.data.simulate_config.SimulateConfig`, started mid-flight
    (three steps already flown); each call advances the swarm by one step. ``warm_start`` switches the
    controller's warm starts on or off (``None``: its default). The returned function's ``stats()``
    gives ``(warm-accepted fraction, mean iterations per QP)`` of the steps since the last call."""

    env, policy = oracle_rollout(cfg, sample_scenarios(seeds, cfg.scenario), 10_000, device)
    controller = next((m for m in policy.modules() if hasattr(m, "warm_start")), None)
    if controller is not None and warm_start is not None:
        controller.warm_start = warm_start and controller.warm_start
    state = {"td": env.reset()}
    counts = {"solves": 0, "warm": 0, "iterations": 0}

    def step() -> None:
        before = getattr(controller, "warm_solves", 0)
        td = policy(state["td"])
        counts["warm"] += getattr(controller, "warm_solves", 0) - before
        mask = td[keys.AGENT_MASK]
        counts["solves"] += int(mask.sum())
        counts["iterations"] += int(td[keys.QP_ITERATIONS][mask].sum())
        _, state["td"] = env.step_and_maybe_reset(td)

    def stats() -> tuple[float, float]:
        n = max(counts["solves"], 1)
        out = counts["warm"] / n, counts["iterations"] / n
        counts.update(solves=0, warm=0, iterations=0)
        return out

    step.stats = stats  # type: ignore[attr-defined]

    for _ in range(3):  # leave the hover start: mid-flight QPs
        step()
    stats()
    return step


def closed_loop_case(size: BenchSize, device: torch.device, warm_start: bool = False) -> Callable[[], object]:
    """One closed-loop env step of ``size.scenarios`` paper-funnel scenarios with the DMPC oracle,
    cold or warm-started."""

    cfg = SimulateConfig()
    cfg.simulation.splits = {"test": size.scenarios}
    return oracle_step(cfg, split_seeds(cfg)["test"], device, warm_start=warm_start)


def kkt_case(size: BenchSize, device: torch.device) -> Callable[[], object]:
    """One Adam step through the KKT layer on ``size.qp_batch`` QPs (a linear plan correction)."""

    inputs = _to(midflight_inputs(size.qp_batch), device)
    layer = KKTLayer("condensed")
    with torch.no_grad():
        target, _ = layer(inputs, inputs.neighbour_plans)
    noise = torch.Generator().manual_seed(0)
    noisy = inputs.neighbour_plans + 0.2 * torch.randn(inputs.neighbour_plans.shape, generator=noise,
                                                       dtype=torch.float64).to(device)
    correction = torch.nn.Linear(3, 3, dtype=torch.float64).to(device)
    optimiser = torch.optim.Adam(correction.parameters(), lr=1e-3)

    def step() -> None:
        optimiser.zero_grad()
        plan, ok = layer(inputs, noisy + correction(noisy))
        ((plan - target) ** 2)[ok].mean().backward()
        optimiser.step()

    return step


def run_bench(device: DeviceName = "cpu", size: Size = "full", out: str | Path | None = None,
              log: Callable[[str], None] = print) -> dict[str, dict[str, float | str]]:
    """Time every row on the CPU and, for ``device="cuda"``, on the GPU; prints the table through
    ``log`` and returns ``{row: {"cpu_ms": ..., "cuda_ms": ...}}`` (a failed cell holds its error)."""
    if size not in SIZES:
        raise ConfigError(f"--size: unknown size {size!r}; choose one of {', '.join(SIZES)}")
    if device not in ("cpu", "cuda"):
        raise ConfigError(f"--device: unknown device {device!r}; choose cpu or cuda")
    if device == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"--device cuda: torch {torch.__version__} sees no CUDA device (torch.version.cuda="
                          f"{torch.version.cuda}); run on a CUDA machine with a CUDA build of torch, or use "
                          "--device cpu")
    spec = SIZES[size]
    devices = [torch.device("cpu")] + ([torch.device("cuda")] if device == "cuda" else [])
    builders: list[tuple[str, Callable[[torch.device], Callable[[], object]]]] = [
        (name, (lambda d, n=name: qp_cases(spec, d)[n])) for name in qp_cases(spec, torch.device("cpu"))]
    builders += [(f"closed-loop step, {spec.scenarios} scenarios", lambda d: closed_loop_case(spec, d)),
                 (f"closed-loop step, {spec.scenarios} scenarios, warm start",
                  lambda d: closed_loop_case(spec, d, warm_start=True)),
                 (f"KKT training step, batch {spec.qp_batch}", lambda d: kkt_case(spec, d))]
    table: dict[str, dict[str, float | str]] = {}
    for name, build in builders:
        row: dict[str, float | str] = {}
        for dev in devices:
            try:
                fn = build(dev)
                row[f"{dev.type}_ms"] = 1e3 * fastest(fn, dev, spec.rounds)
                if name.endswith("warm start"):
                    row["warm_accepted"], row["iterations"] = fn.stats()  # type: ignore[attr-defined]
            except (RuntimeError, NotImplementedError, torch.OutOfMemoryError) as err:
                row[f"{dev.type}_ms"] = f"failed: {str(err).splitlines()[0][:120]}"
        table[name] = row
    text = format_table(table, spec, [d.type for d in devices])
    log(text)
    if out is not None:
        info = {"size": size, "torch": torch.__version__, "threads": torch.get_num_threads(),
                "cuda_device": torch.cuda.get_device_name(0) if device == "cuda" else None, "rows": table}
        atomic_write_text(out, json.dumps(info, indent=1))
    return table


def format_table(table: dict[str, dict[str, float | str]], spec: BenchSize, devices: list[str]) -> str:
    """Markdown: one row per stage, one column per device, and CPU / CUDA when both ran.

    >>> print(format_table({"QP forward, batch 2": {"cpu_ms": 4.0}}, SIZES["tiny"], ["cpu"]))  # doctest: +ELLIPSIS
    bench (fastest of 1 after a warm-up; torch ... threads)
    | stage | cpu ms |
    |---|---|
    | QP forward, batch 2 | 4.000 |
    """
    header = ["stage", *(f"{d} ms" for d in devices)] + (["cpu / cuda"] if "cuda" in devices else [])
    lines = [f"bench (fastest of {spec.rounds} after a warm-up; torch {torch.__version__}, "
             f"{torch.get_num_threads()} threads)", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for name, row in table.items():
        cells = [name] + [f"{v:.3f}" if isinstance(v, float) else str(v) for v in (row[f"{d}_ms"] for d in devices)]
        if "cuda" in devices:
            cpu, cuda = row.get("cpu_ms"), row.get("cuda_ms")
            cells.append(f"{cpu / cuda:.2f}" if isinstance(cpu, float) and isinstance(cuda, float) else "–")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
