"""``ClosedLoopEval``: a predictor in every drone's DMPC loop, episodes simulated to the end (Lightning).

Every drone predicts its ≤ K neighbours' plans with the predictor under test (through
:class:`swarmcast.predictors.closed_loop_predictor.ClosedLoopPredictor` for learned ones) and feeds them to its own QP.
The scenarios are the test split of a dataset (``ScenarioDataModule``), so every row of a table runs
on the same seeds, the same obstacles and the same DMPC settings as the oracle that made the data.
Batches are lists of seeds; under a Lightning strategy (e.g. ``ddp``) the distributed sampler
shards them over ranks. Each finished episode is written to ``output_dir/episodes/<seed>.pt``
(:mod:`swarmcast.eval.episodes`), so an interrupted evaluation resumes where it stopped; rank 0
aggregates at the end (:mod:`swarmcast.eval.summary`)::

    logs    cost/{migration,effort,safe_agent,safe_obstacle,cohesion,total} (units of 1e5, scenario mean),
            distance/{min,avg,max}_distance, distance/min_obstacle_distance (m), safety/collisions,
            episode/success_rate, qp/failures, pred/fallbacks, pred/through_obstacle (predictions entering an
            obstacle, counted, never passed on as such a failure), pred/error_step_{1..16}, pred/rmse_step_{h}
            (m, against the plans the neighbours really computed), pred/ade; plots; summary.json

Example:
    >>> from swarmcast.core.registry import role_class
    >>> from swarmcast.eval.task import ClosedLoopEval
    >>> ClosedLoopEval(row="oracle", predictor={"class_path": role_class("oracle").__name__}).row
    'oracle'
"""

from __future__ import annotations

import copy
import inspect
import json
from pathlib import Path
from typing import Any

import lightning as L
import matplotlib.pyplot as plt
import torch
from torch.utils.data import DataLoader

from swarmcast.core import keys
from swarmcast.core.config import ConfigError, config_hash, from_mapping, to_mapping
from swarmcast.core.contracts import Predictor, controller_context, message_codec
from swarmcast.core.files import atomic_write_text, set_aside
from swarmcast.core.fingerprint import code_fingerprint
from swarmcast.core.output import HookBar, is_verbose
from swarmcast.core.recipes import load_recipe
from swarmcast.core.registry import check_spec, instantiate, plugin_versions
from swarmcast.core.tracking import git_sha, logger_figure, tag_logger
from swarmcast.data.features import FeatureConfig
from swarmcast.data.manifest import DatasetError, check_delivery, read_manifest
from swarmcast.data.simulate_config import SimulateConfig
from swarmcast.eval.episodes import episode_done, jsonable, load_records, read_json_file, write_episode
from swarmcast.eval.summary import figures, format_summary, summarise_records
from swarmcast.predictors.closed_loop_predictor import (
    PRED_FALLBACK,
    ClosedLoopPredictor,
    MessageEncoding,
    MessagePolicy,
    PredictionErrorProbe,
)
from swarmcast.predictors.weights import build_predictor, trained_predictor, weights_stamp
from swarmcast.qp.solve import Backend
from swarmcast.sim.comm import recorded_regime, regime
from swarmcast.sim.metrics import MetricsConfig, episode_metrics
from swarmcast.sim.quantize import FLOAT_BITS, check_bits
from swarmcast.sim.rollout import build_rollout, build_transforms, run_episodes, to_episodes
from swarmcast.sim.scenario import sample_scenarios

#: Scenario settings that choose which of the same kind of scenarios a dataset holds, not their kind:
#: the benchmark's test set draws its sizes in turn (``stratified``) from the range a training set
#: drew them from at random, and its weights fly it.
SAMPLING_ONLY = {"scenario": ("n_agents_draw",)}


def _comparable(section: str, config: dict[str, Any]) -> dict[str, Any]:
    """A dataset config's ``section`` without the settings that only pick scenarios (:data:`SAMPLING_ONLY`).

    >>> _comparable("scenario", {"scenario": {"n_agents_draw": "stratified", "init": "dart"}})
    {'init': 'dart'}
    """
    values = dict(config.get(section) or {})
    for key in SAMPLING_ONLY.get(section, ()):
        values.pop(key, None)
    return values


class ScenarioDataModule(L.LightningDataModule):
    """Seeds of one split of a dataset, in batches of ``scenarios_per_batch`` (one env batch each).

    Example:
        >>> dm = ScenarioDataModule("datasets/tiny", scenarios_per_batch=2)
        >>> dm.split
        'test'
    """

    def __init__(self, dataset: str, split: str = "test", scenarios_per_batch: int = 4,
                 max_scenarios: int | None = None) -> None:
        super().__init__()
        if isinstance(scenarios_per_batch, bool) or not isinstance(scenarios_per_batch, int) or scenarios_per_batch < 1:
            raise ConfigError(f"data.scenarios_per_batch must be an integer >= 1 (scenarios per env batch), "
                              f"got {scenarios_per_batch!r}")
        if max_scenarios is not None and (isinstance(max_scenarios, bool) or not isinstance(max_scenarios, int)
                                          or max_scenarios < 1):
            raise ConfigError(f"data.max_scenarios must be an integer >= 1 or null (all of the split), "
                              f"got {max_scenarios!r}")
        self.dataset, self.split = dataset, split
        self.scenarios_per_batch, self.max_scenarios = scenarios_per_batch, max_scenarios
        self.manifest: dict[str, Any] | None = None
        self.sim_config = None
        self.seeds: list[int] = []

    def setup(self, stage: str | None = None) -> None:
        manifest = read_manifest(self.dataset)
        if manifest.get("status") != "complete":
            raise DatasetError(f"{self.dataset} is not complete; finish it with swarmcast simulate first")
        seeds = manifest.get("seeds", {}).get(self.split)
        if not seeds:
            known = sorted(manifest.get("seeds", {}))
            raise DatasetError(f"{self.dataset} has no {self.split!r} split (splits: {known}); "
                               "set data.split to one of them")
        self.manifest = manifest
        self.sim_config = from_mapping(SimulateConfig, manifest["config"])
        self.seeds = list(seeds[: self.max_scenarios] if self.max_scenarios else seeds)

    @property
    def dataset_hash(self) -> str:
        return str((self.manifest or {}).get("config_hash", ""))

    def test_dataloader(self) -> DataLoader:
        size = self.scenarios_per_batch
        chunks = [self.seeds[i : i + size] for i in range(0, len(self.seeds), size)]
        return DataLoader(chunks, batch_size=None, shuffle=False, collate_fn=lambda seeds: seeds)


class ClosedLoopEval(L.LightningModule):
    """Closed-loop evaluation of one predictor under one channel condition (one table cell).

    Args:
        row: the name in tables (e.g. ``"Fused + KKT"``).
        recipe: the training recipe of a learned row: the predictor and its trained weights come from
            it (:func:`swarmcast.predictors.weights.trained_predictor`); ``checkpoint`` overrides the weights.
        predictor: instead of a recipe, a ``{"class_path", "init_args"}`` spec of a parameter-free
            predictor (the oracle, constant velocity, a plugin); env-level predictors (reading
            ``("message",·)``) run as they are, per-sample ones through ``ClosedLoopPredictor``.
        channels: channel transforms after the sensing model, as class_path specs (default: the
            dataset's channel). Every regime argument a spec leaves out (``n_neighbours``,
            ``comm_range``, ``neighbour_rule``, ``lookahead``, ``delivery``) takes the dataset's
            channel's value; a spec that sets another regime value is refused (``delivery`` excepted).
        controller: the controller every drone flies, a ``{"class_path", "init_args"}`` spec of the
            ``controllers`` kind (default: the dataset's controller, the one ``swarmcast simulate``
            flew); built with the dataset's DMPC problem, drone model, ``backend`` and solver options.
        noise: sensing σ (m); default the dataset's.
        fresh_age, max_message_age: see ``ClosedLoopPredictor``.
        bits, z_limit: bits per latent number on the radio (``None`` = float32) over
            ``[-z_limit, z_limit]``; see ``ClosedLoopPredictor`` (a codec's ``z`` only).
        message_policy: ``"predictor"`` (the learned model) or ``"hold"`` (the control row of a message
            predictor: its codec decodes the latest message, re-aligned by its age).
        message_encoding: ``"once"`` (one fixed ``z`` per broadcast) or ``"per_step"`` (deviation: the
            earlier re-encoding of the received plan at every step); see ``ClosedLoopPredictor``.
        backend: the DMPC's QP backend.
        output_dir: where episodes and the summary go (resumable).
        steps: episode length (default the dataset's).
        tags: extra tags for the tracking run (sweep, cell, L, period, p_loss, …).
        allow_untrained: fly a recipe's learned predictor even if no weights are loaded (random weights,
            on purpose); otherwise that is an error naming the recipe.
    """

    def __init__(self, row: str, recipe: str | None = None, predictor: dict[str, Any] | None = None,
                 checkpoint: str | None = None, channels: list[dict[str, Any]] | None = None,
                 noise: float | None = None, fresh_age: int = 1, max_message_age: int = 8,
                 bits: int | None = None, z_limit: float = 4.0, message_policy: MessagePolicy = "predictor",
                 message_encoding: MessageEncoding = "once", backend: Backend = "condensed",
                 output_dir: str = "runs/eval/default",
                 steps: int | None = None, tags: dict[str, str] | None = None,
                 allow_untrained: bool = False, controller: dict[str, Any] | None = None) -> None:
        super().__init__()
        if (recipe is None) == (predictor is None):
            raise ConfigError(f"model: give exactly one of recipe (a trained row) or predictor (a class_path "
                              f"spec) for row {row!r}")
        if noise is not None and not noise >= 0:
            raise ConfigError(f"model.noise must be >= 0 metres, got {noise}")
        try:
            check_bits(bits, "model.bits")
        except ValueError as error:
            raise ConfigError(str(error)) from None
        if isinstance(z_limit, bool) or not isinstance(z_limit, int | float) or not z_limit > 0:
            raise ConfigError(f"model.z_limit must be a number > 0 (the latent's range per number), got {z_limit!r}")
        if message_policy not in ("predictor", "hold"):
            raise ConfigError(f"model.message_policy must be 'predictor' or 'hold', got {message_policy!r}")
        if message_encoding not in ("once", "per_step"):
            raise ConfigError(f"model.message_encoding must be 'once' or 'per_step', got {message_encoding!r}")
        self.save_hyperparameters()
        self.row = row
        self._predictor = None
        self._info: dict[str, Any] = {}
        self._dm: ScenarioDataModule | None = None
        self._cell_hash: str | None = None
        self._regime: dict[str, Any] | None = None
        self._channels: list = []
        self._controller_class: type | None = None
        self._bar = HookBar()

    # --- building ----------------------------------------------------------------------------
    @property
    def out_dir(self) -> Path:
        return Path(self.hparams.output_dir)

    def prepare(self, datamodule: ScenarioDataModule) -> None:
        """Attach the scenarios (set up) and build the predictor and channels: fails early on bad input."""
        if getattr(datamodule, "sim_config", None) is None:
            datamodule.setup("test")
        self._dm = datamodule
        self._cell_hash, self._regime = None, None
        self.build_predictor()
        self._channels = self.build_transforms(self._sim_config())[1:]
        self.build_controller(self._sim_config())

    def _sim_config(self):
        dm = self._dm
        if getattr(dm, "sim_config", None) is None:
            raise DatasetError("ClosedLoopEval needs a ScenarioDataModule (data.dataset) to know the scenarios")
        cfg = copy.deepcopy(dm.sim_config)
        if self.hparams.steps is not None:
            cfg.simulation.steps = int(self.hparams.steps)
        return cfg

    def build_predictor(self):
        """The predictor under test as the env runs it (cached)."""
        if self._predictor is not None:
            return self._predictor

        if self.hparams.recipe is not None:
            predictor, info = trained_predictor(self.hparams.recipe, self.hparams.checkpoint,
                                                allow_untrained=self.hparams.allow_untrained)
            self._check_dataset(self.hparams.recipe, info.get("trained_on") or [])
        else:
            predictor = build_predictor(self.hparams.predictor)
            info = {"predictor": type(predictor).__name__, "checkpoint": "", "features": {}}
        env_keys = {keys.MSG_RECEIVED, keys.MSG_AGE, keys.MSG_VALID, keys.AGENT_POS_MEASURED, keys.AGENT_MASK,
                    keys.AGENT_NEIGHBOURS, keys.AGENT_VEL, keys.STEP_COUNT, keys.SCENARIO_GOAL,
                    keys.OBSTACLE_CENTER, keys.OBSTACLE_AXES, keys.AGENT_PREV_PLAN}
        if not set(map(tuple, predictor.in_keys)) <= env_keys:
            try:
                predictor = ClosedLoopPredictor(predictor, FeatureConfig(**info["features"]),
                                                fresh_age=self.hparams.fresh_age,
                                                max_message_age=self.hparams.max_message_age,
                                                bits=self.hparams.bits, z_limit=self.hparams.z_limit,
                                                message_policy=self.hparams.message_policy,
                                                message_encoding=self.hparams.message_encoding)
            except ValueError as error:
                raise ConfigError(f"model ({self.row}): {error}") from None
        elif self.hparams.message_policy != "predictor":
            raise ConfigError(f"model.message_policy = {self.hparams.message_policy!r} needs a learned message "
                              f"predictor, but {type(predictor).__name__} reads the env's messages itself")
        self._predictor, self._info = predictor, info
        return predictor

    def _check_dataset(self, recipe: str, records: list[dict[str, Any]]) -> None:
        """The model must have been trained on scenarios like these (same scenario/DMPC/model/channel
        config): the datasets its checkpoints record (as fit resolved them, ``--data.dataset`` included),
        else, for a checkpoint from before that record, the recipe's ``data.dataset``."""

        if not records:
            trained_on = (load_recipe(recipe).get("data") or {}).get("dataset")
            if not trained_on or not Path(trained_on, "manifest.json").is_file():
                return
            records = [{"path": trained_on, "config": read_manifest(trained_on)["config"]}]
        for record in records:
            self._check_trained_on(recipe, str(record.get("path", "?")), record.get("config") or {})

    def _check_trained_on(self, recipe: str, trained_on: str, theirs: dict[str, Any]) -> None:
        mine = self._dm.manifest["config"]
        for section in ("scenario", "dmpc", "model", "channel"):
            if config_hash(_comparable(section, theirs)) != config_hash(_comparable(section, mine)):
                raise DatasetError(
                    f"{recipe} was trained on {trained_on}, whose {section} settings differ from "
                    f"{self._dm.dataset}'s; evaluate on a dataset of the same scenarios "
                    f"(or retrain): {section} = {theirs.get(section)} vs {mine.get(section)}")

    def channel_specs(self, cfg) -> list[dict[str, Any]]:
        """The cell's channel specs (default: the dataset's channel), each checked against the plugin
        (:func:`swarmcast.core.registry.check_spec`; a spec without class_path takes the ``channel`` role)."""

        specs = copy.deepcopy(self.hparams.channels or [to_mapping(cfg.channel)])
        if self.hparams.bits is not None and self._sends_plans():
            for spec in specs:  # a plan message is quantized by its channel (a codec's latent by the wrapper)
                args = spec.setdefault("init_args", {}) if isinstance(spec, dict) else {}
                if isinstance(args, dict):
                    args.setdefault("bits", self.hparams.bits)
        for n, spec in enumerate(specs):
            if not isinstance(spec, dict):
                raise ConfigError(f"model.channels[{n}] must be {{class_path: Name, init_args: {{...}}}}, got {spec!r}")
            check_spec(spec, "channels", role="channel", where=f"model.channels[{n}]")
        return specs
    def _sends_plans(self) -> bool:
        """Whether the messages of this cell are raw plans (a predictor without a message codec)."""
        predictor = self.build_predictor()
        return message_codec(getattr(predictor, "predictor", predictor)) is None

    def controller_spec(self, cfg) -> Any:
        """The cell's controller spec: its own ``controller``, else the dataset's (what simulate flew)."""
        return copy.deepcopy(self.hparams.controller) if self.hparams.controller else cfg.controller

    def build_controller(self, cfg) -> Any:
        """The cell's controller, built once up front the way the rollout builds it (fails early, one
        :class:`~swarmcast.core.registry.PluginError` naming ``model.controller``)."""
        spec = self.controller_spec(cfg)
        if self.hparams.controller is not None and not isinstance(spec, dict):
            raise ConfigError(f"model.controller must be {{class_path: Name, init_args: {{...}}}}, got {spec!r}")
        controller = instantiate(spec, "controllers", role="controller",
                                 where="model.controller" if self.hparams.controller else "dataset controller",
                                 context=controller_context(cfg.dmpc, cfg.model, self.hparams.backend,
                                                            cfg.simulation.solver_options))
        self._controller_class = type(controller)
        return controller

    @property
    def controller_name(self) -> str:
        """The class name of the controller this cell flies (``""`` before :meth:`prepare`)."""
        return "" if self._controller_class is None else self._controller_class.__name__

    def plugin_classes(self) -> list[type]:
        """Every plugin class this cell flies: the predictor and the predictors inside it, the
        sensing model and channels, the controller (framework classes, e.g. the closed-loop wrapper,
        left out). Call after :meth:`prepare`."""
        found = [type(m) for m in self.build_predictor().modules() if isinstance(m, Predictor)]
        found += [type(c) for c in self.build_transforms(self._sim_config())]
        found += [self._controller_class] if self._controller_class is not None else []
        return [cls for cls in dict.fromkeys(found) if cls.__module__.split(".")[0] != "swarmcast"]

    def code(self) -> str:
        """The code fingerprint of this cell: the framework and the plugins it flies
        (:meth:`plugin_classes`, plus the dataset's controller and sensing model)."""
        cfg = self._sim_config()
        return code_fingerprint([*self.plugin_classes(), cfg.controller.class_path, cfg.sensing.class_path])

    def plugin_tags(self) -> dict[str, str]:
        """``{"plugin.<Class>": "dist==version"}`` for every plugin of :meth:`plugin_classes`
        (``unregistered`` for a class reached by dotted path only)."""
        versions = plugin_versions()
        return {f"plugin.{cls.__name__}": versions.get(cls.__name__, "unregistered")
                for cls in sorted(self.plugin_classes(), key=lambda c: c.__name__)}

    def channel_tags(self) -> dict[str, str]:
        """``channel.<arg>`` of the cell's channels as they were built (the resolved regime, with
        the values taken from the dataset, and ``delivery``), then the specs' other init_args; the
        first channel that has an argument names it."""
        tags: dict[str, str] = {}
        for channel in self._channels:
            for name, value in (recorded_regime(channel) or {}).items():
                tags.setdefault(f"channel.{name}", str(value))
        for spec in self.channel_specs(self._sim_config()):
            for name, value in (spec.get("init_args") or {}).items():
                tags.setdefault(f"channel.{name}", str(value))
        return tags

    def sigma(self, cfg) -> float:
        return cfg.sensing.sigma if self.hparams.noise is None else float(self.hparams.noise)

    def dataset_regime(self, cfg) -> dict[str, Any]:
        """The communication regime the dataset was simulated in (its channel's neighbour count,
        range, rule, lookahead and delivery, :func:`swarmcast.sim.comm.recorded_regime`): the defaults
        of every channel of the cell; the dataset's channel is built once, by the registry."""

        if getattr(self, "_regime", None) is None:
            channel = instantiate(cfg.channel, "channels", role="channel", where="dataset channel",
                                  defaults={"n_neighbours": cfg.dmpc.n_neighbours})
            self._regime = recorded_regime(channel) or {"n_neighbours": cfg.dmpc.n_neighbours}
        return dict(self._regime)
    def build_transforms(self, cfg) -> list:
        """Sensing and channel transforms of this cell (built once up front to fail early). Channel
        arguments the cell leaves out take the dataset's regime; a cell that sets another value is
        refused (mixing regimes), naming both values."""

        expected = self.dataset_regime(cfg)
        transforms = build_transforms(self.sigma(cfg), cfg.sensing.component(), self.channel_specs(cfg), expected)
        for n, channel in enumerate(transforms[1:]):
            if hasattr(channel, "delivery"):
                check_delivery(self._dm.manifest, self._dm.dataset, type(channel).__name__, channel.delivery)
            mine = regime(channel)
            for name, value in (mine or {}).items():
                if name in expected and value != expected[name] and not (
                        name == "lookahead" and expected.get("neighbour_rule") == "nearest" == mine["neighbour_rule"]):
                    raise ConfigError(
                        f"model.channels[{n}] ({type(channel).__name__}): {name} = {value!r} but dataset "
                        f"{self._dm.dataset} was simulated with {name} = {expected[name]!r}; a cell cannot mix "
                        f"regimes: drop {name} from the cell or evaluate on a dataset simulated with it")
        return transforms

    def cell_hash(self) -> str:
        """What determines this cell's episodes (recipe content, weights' files, channel, noise, code …)."""
        if self._cell_hash is None:
            self._cell_hash = self._compute_cell_hash()
        return self._cell_hash

    def _compute_cell_hash(self) -> str:
        hp = dict(self.hparams)
        hp.pop("output_dir", None)
        hp.pop("tags", None)
        hp.pop("row", None)
        if hp.get("recipe"):
            hp["recipe_content"] = load_recipe(hp["recipe"])
        info = self._info or {}
        hp["weights"] = [weights_stamp(path) for path in filter(None, str(info.get("checkpoint", "")).split(";"))]
        hp["dataset"] = self._dm.dataset_hash
        cfg = self._sim_config()
        hp["noise"] = cfg.sensing.sigma if hp.get("noise") is None else float(hp["noise"])
        hp["channels"] = hp.get("channels") or [to_mapping(cfg.channel)]
        hp["controller"] = hp.get("controller") or to_mapping(cfg.controller)
        size = self._dm.scenarios_per_batch  # the scenarios and their env batches (max_scenarios, split)
        hp["scenario_batches"] = [self._dm.seeds[i : i + size] for i in range(0, len(self._dm.seeds), size)]
        hp["steps"] = cfg.simulation.steps
        hp["code"] = self.code()
        return config_hash(hp)

    # --- Lightning hooks ---------------------------------------------------------------------
    def setup(self, stage: str) -> None:
        self.prepare(self.trainer.datamodule)
        if self.trainer.is_global_zero:
            (self.out_dir / "episodes").mkdir(parents=True, exist_ok=True)
            stamp = self.out_dir / "cell.json"
            mine = {"cell_hash": self.cell_hash(), "row": self.row, "hparams": jsonable(dict(self.hparams))}
            if stamp.is_file():
                old = read_json_file(stamp, "the episodes beside it are simulated again")
                if old is None or old.get("cell_hash") != mine["cell_hash"]:
                    # Another (or an unknown) configuration's episodes: not resumable; moved aside, never deleted.
                    set_aside(self.out_dir / "episodes", "bak")
                    (self.out_dir / "episodes").mkdir()
            atomic_write_text(stamp, json.dumps(mine, indent=1))
        self.trainer.strategy.barrier()

    def on_test_start(self) -> None:
        self._bar = HookBar()
        if self.trainer.is_global_zero and not is_verbose():
            batches = sum(int(n) for n in self.trainer.num_test_batches)
            self._bar.open(batches * self._sim_config().simulation.steps, str(self.row))

    def on_test_end(self) -> None:
        self._bar.close()

    def _on_step(self, _k: int) -> None:
        self._bar.update(1)

    def episode_done(self, seed: int) -> bool:
        """Whether ``seed``'s episode is stored and readable (:func:`swarmcast.eval.episodes.episode_done`)."""
        return episode_done(self.out_dir, seed)

    def episodes_done(self) -> bool:
        """Whether every episode of the scenarios is on disk and readable (damaged files moved aside)."""
        return all([self.episode_done(int(s)) for s in self._dm.seeds])

    def test_step(self, seeds: list[int], batch_idx: int) -> None:
        todo = [int(s) for s in seeds if not self.episode_done(int(s))]
        if not todo:
            self._bar.update(self._sim_config().simulation.steps)  # resumed: already simulated
        if todo:
            for seed, record in zip(todo, self.run_episodes(todo), strict=True):
                write_episode(self.out_dir, seed, record)

    def run_episodes(self, seeds: list[int]) -> list[dict[str, Any]]:
        """Simulate ``seeds`` as one env batch with the predictor under test; one record per episode."""

        cfg = self._sim_config()
        scenarios = sample_scenarios(seeds, cfg.scenario)
        predictor = self.build_predictor()
        predictor.reset()  # a new batch of episodes
        probe = PredictionErrorProbe()
        env, policy = build_rollout(
            scenarios, cfg.simulation.steps, predictor, model=cfg.model, dmpc=cfg.dmpc, sigma=self.sigma(cfg),
            sensing=cfg.sensing.component(), channels=self.channel_specs(cfg), controller=self.controller_spec(cfg),
            backend=self.hparams.backend, solver_options=cfg.simulation.solver_options, probes=[probe],
            channel_defaults=self.dataset_regime(cfg))
        torch.manual_seed(int(seeds[0]))  # sampled messages: reproducible per batch
        rollout = run_episodes(env, policy, cfg.simulation.steps, on_step=self._on_step)
        episodes = to_episodes(rollout, scenarios, MetricsConfig.from_dmpc(cfg.dmpc))
        metrics = episode_metrics(episodes, MetricsConfig.from_dmpc(cfg.dmpc))
        errors = probe.summary()
        has_fallback = PRED_FALLBACK in rollout.keys(include_nested=True)
        fallbacks = rollout.get(PRED_FALLBACK).sum((1, 2, 3)) if has_fallback else torch.zeros(len(seeds))
        records = []
        for n, seed in enumerate(seeds):
            records.append({
                "seed": seed,
                "metrics": {k: v[n].clone() for k, v in metrics.items()},
                "qp_failures": int(episodes[keys.EPISODE_QP_FAILURES][n]),
                "fallbacks": int(fallbacks[n]),
                "error_sum": errors["error"][n].clone(), "squared_sum": errors["squared"][n].clone(),
                "error_count": float(errors["count"][n]), "inside_obstacle": float(errors["inside"][n]),
                "pos": episodes[keys.AGENT_POS][n].clone(), "mask": episodes[keys.AGENT_MASK][n].clone(),
                "obstacle_center": episodes[keys.OBSTACLE_CENTER][n].clone(),
                "obstacle_axes": episodes[keys.OBSTACLE_AXES][n].clone(),
                "goal": episodes[keys.SCENARIO_GOAL][n].clone(),
            })
        return records

    def on_test_epoch_end(self) -> None:
        self.trainer.strategy.barrier()
        if not self.trainer.is_global_zero:
            return
        records = self.load_records()
        summary = summarise_records(records)
        cfg = self._sim_config()
        summary_tags = {"row": self.row, "cell_hash": self.cell_hash(), "predictor": self._info.get("predictor", ""),
                        "controller": self.controller_name, "dataset_hash": self._dm.dataset_hash,
                        **self.message_tags(), **(self.hparams.tags or {})}
        atomic_write_text(self.out_dir / "summary.json",
                          json.dumps({"tags": summary_tags, "metrics": summary}, indent=1))
        self.summary = summary
        print(format_summary(self.row, summary, self.out_dir))
        logger = self.trainer.logger
        if logger is not None:


            logger.log_metrics({k: v for k, v in summary.items() if v == v and abs(v) != float("inf")})
            tag_logger(logger, {**summary_tags, **self.plugin_tags(), "job": "closed_loop_eval", "git_sha": git_sha(),
                                "checkpoint": self._info.get("checkpoint", "")[:5000]})
            for fig, name in self.figures(records, cfg):
                logger_figure(logger, fig, name)
                plt.close(fig)

    def message_tags(self) -> dict[str, str]:
        """What travels on the radio in this cell: ``message_policy``, ``message_encoding``, ``bits``
        (``"32"`` = float32), ``z_limit`` and ``message_numbers`` (the codec's latent numbers; ``""``
        without a codec)."""
        numbers = getattr(self.build_predictor(), "message_numbers", None)
        bits = self.hparams.bits
        return {"message_policy": str(self.hparams.message_policy),
                "message_encoding": str(self.hparams.message_encoding),
                "bits": str(FLOAT_BITS if bits is None else bits),
                "z_limit": str(float(self.hparams.z_limit)), "message_numbers": "" if numbers is None else str(numbers)}

    def load_records(self) -> list[dict[str, Any]]:
        return load_records(self.out_dir, self._dm.seeds)

    def figures(self, records: list[dict[str, Any]], cfg) -> list[tuple[Any, str]]:
        return figures(records, cfg, self.row)

    def configure_optimizers(self) -> None:
        return None


def eval_arguments() -> list[str]:
    """The arguments of :class:`ClosedLoopEval` (a closed-loop recipe's ``model:``, a sweep cell's keys).

    >>> "controller" in eval_arguments() and "channels" in eval_arguments()
    True
    """
    return list(inspect.signature(ClosedLoopEval.__init__).parameters)[1:]
