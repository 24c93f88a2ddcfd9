"""The ``simulate`` job's configuration: a recipe (``recipes/<preset>/simulate.yaml``) maps to
:class:`SimulateConfig`; every section is strict (unknown keys and wrong types are errors naming the
field). Scenario seeds are ``seed * 1_000_000 + split_index * 100_000 + i`` so that splits never share
a scenario and a scenario's content depends only on its own seed (the job itself:
:mod:`swarmcast.data.simulate`).

Example:
    >>> from swarmcast.data.simulate_config import SimulateConfig, split_seeds
    >>> cfg = SimulateConfig()
    >>> split_seeds(cfg)["test"][:2]
    [100000, 100001]
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
from pathlib import Path
from typing import Any

from swarmcast.core.config import ConfigError, config_hash, from_mapping, to_mapping
from swarmcast.core.recipes import load_recipe
from swarmcast.core.registry import ComponentSpec
from swarmcast.data.manifest import CONFIG_SECTIONS
from swarmcast.dmpc.problem import DMPCConfig
from swarmcast.qp.solve import Backend
from swarmcast.sim.dynamics import ModelConfig
from swarmcast.sim.scenario import ScenarioConfig


@dataclasses.dataclass
class SimulationSettings:
    """Episode count and length, sharding and the QP backend."""

    seed: int = 0
    steps: int = 150
    splits: dict[str, int] = dataclasses.field(default_factory=lambda: {"train": 300, "test": 50})
    shard_size: int = 5
    backend: Backend = "condensed"
    solver_options: dict[str, Any] = dataclasses.field(default_factory=dict)

    def validate(self) -> None:
        if self.steps <= 0:
            raise ValueError(f"simulation.steps must be > 0, got {self.steps}")
        if self.shard_size <= 0:
            raise ValueError(f"simulation.shard_size must be > 0, got {self.shard_size}")
        if self.seed < 0:
            raise ValueError(f"simulation.seed must be >= 0, got {self.seed}")
        if not self.splits:
            raise ValueError("simulation.splits must name at least one split, e.g. {train: 300, test: 50}")
        for name, count in self.splits.items():
            if not isinstance(count, int) or isinstance(count, bool) or count < 0:
                raise ValueError(f"simulation.splits.{name} must be an integer >= 0, got {count!r}")
            if count >= 100_000:
                raise ValueError(f"simulation.splits.{name} must be < 100000 scenarios, got {count}")
        if len(self.splits) > 10:
            raise ValueError("simulation.splits: at most 10 splits")


@dataclasses.dataclass
class SensingConfig(ComponentSpec):
    """Measurement noise σ (m) on sensed positions (0 disables it), applied by the sensing model
    ``class_path`` (default: the ``sensing`` role) built as ``cls(sigma=σ, **init_args)``: a
    :class:`~swarmcast.core.registry.ComponentSpec` with ``sigma`` beside it."""

    sigma: float = 0.004

    def component(self) -> ComponentSpec:
        """The sensing model's spec alone (``sigma`` is passed separately)."""
        return ComponentSpec(self.class_path, dict(self.init_args))

    def validate(self) -> None:
        if not self.sigma >= 0:
            raise ValueError(f"sensing.sigma must be >= 0 metres, got {self.sigma}")


@dataclasses.dataclass
class TrainerSettings:
    """Lightning Trainer arguments for sharding scenarios over ranks."""

    accelerator: str = "cpu"
    devices: int = 1
    num_nodes: int = 1
    strategy: str = "auto"
    threads_per_rank: int = 1


@dataclasses.dataclass
class TrackingSettings:
    """MLflow: ``uri`` defaults to an embedded sqlite store ``sqlite:///<runs_dir>/mlflow.db``."""

    enabled: bool = True
    uri: str | None = None
    runs_dir: str = "runs"
    experiment: str = "swarmcast-simulate"
    run_name: str | None = None


@dataclasses.dataclass
class SimulateConfig:
    """Everything ``swarmcast simulate`` needs. Sections mirror the recipe's top-level keys."""

    simulation: SimulationSettings = dataclasses.field(default_factory=SimulationSettings)
    scenario: ScenarioConfig = dataclasses.field(default_factory=ScenarioConfig)
    dmpc: DMPCConfig = dataclasses.field(default_factory=DMPCConfig)
    model: ModelConfig = dataclasses.field(default_factory=ModelConfig)
    sensing: SensingConfig = dataclasses.field(default_factory=SensingConfig)
    channel: ComponentSpec = dataclasses.field(default_factory=ComponentSpec)  # role "channel"
    predictor: ComponentSpec = dataclasses.field(default_factory=ComponentSpec)  # role "oracle"
    controller: ComponentSpec = dataclasses.field(default_factory=ComponentSpec)  # role "controller"
    trainer: TrainerSettings = dataclasses.field(default_factory=TrainerSettings)
    tracking: TrackingSettings = dataclasses.field(default_factory=TrackingSettings)
    output_dir: str = "datasets/default"

    def dataset_mapping(self) -> dict[str, Any]:
        """The part of the config that determines the dataset's content (hashed into the manifest)."""
        full = to_mapping(self)
        return {k: full[k] for k in CONFIG_SECTIONS}

    def dataset_hash(self) -> str:
        return config_hash(self.dataset_mapping())


def load_simulate_config(
    path: str | Path | None,
    out: str | None = None,
    seed: int | None = None,
    scenarios: int | None = None,
    steps: int | None = None,
) -> SimulateConfig:
    """Parse a recipe and apply the command-line overrides.

    ``scenarios`` sets the size of the first split (``train``); the other splits keep theirs.
    """
    data = load_recipe(path) if path is not None else {}
    try:
        cfg = from_mapping(SimulateConfig, data)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}" if path is not None else str(err)) from err
    if out is not None:
        cfg.output_dir = out
    if seed is not None:
        cfg.simulation.seed = seed
    if steps is not None:
        cfg.simulation.steps = steps
    if scenarios is not None:
        first = next(iter(cfg.simulation.splits))
        cfg.simulation.splits = {**cfg.simulation.splits, first: scenarios}
    try:
        cfg.simulation.validate()
    except ValueError as err:
        raise ConfigError(f"{err} (from the command line)") from err
    return cfg


def check_output_dir(path: str | Path, where: str = "output_dir") -> None:
    """:class:`ConfigError` before any work if the dataset folder cannot be written: an existing
    regular file (or a file on the way to it), or a folder (or its nearest existing parent) in which
    a file cannot be created (read-only folder or file system)."""

    target = Path(path)
    if target.exists() and not target.is_dir():
        raise ConfigError(f"{where}: {target} is an existing file, not a folder; name a new folder or an "
                          "existing dataset folder")
    folder = target
    while not folder.exists():
        folder = folder.parent
    if not folder.is_dir():
        raise ConfigError(f"{where}: {target} cannot be created: {folder} is a file, not a folder; name "
                          "another folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=".swarmcast-write-check-", dir=folder)
    except OSError as err:
        raise ConfigError(f"{where}: cannot write in {folder} ({err.strerror or err}); name a writable folder or "
                          "make it writable") from err
    os.close(fd)
    os.unlink(probe)  # our own empty probe file


def split_seeds(cfg: SimulateConfig) -> dict[str, list[int]]:
    """Scenario seeds per split (see the module docstring)."""
    base = cfg.simulation.seed * 1_000_000
    return {name: [base + j * 100_000 + i for i in range(count)]
            for j, (name, count) in enumerate(cfg.simulation.splits.items())}
