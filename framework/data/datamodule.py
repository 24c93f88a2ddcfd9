"""Predictor training data: a simulated dataset as (ego, target, step) samples for Lightning.

``PredictionDataModule`` loads a dataset folder (``docs/dataset.md``), refuses one whose horizon,
history or drone count does not fit the model, splits the train split into train/val **by
scenario** (never by step: consecutive steps of a scenario are nearly identical), and serves
``swarmcast.data.features`` TensorDict batches ``[b]``. Features are pre-built once at ``setup`` when
they fit in ``prebuild_max_bytes`` (≈8.7 kB per sample with 14 drones), otherwise each batch is
built from the sample index on the fly. Training batches get the previous-plan noise
augmentation, drawn fresh for every batch (so fresh every epoch).

Example:
    >>> from swarmcast.data.datamodule import PredictionDataModule
    >>> dm = PredictionDataModule("datasets/tiny", batch_size=64, max_samples=10_000)
    >>> dm.features.history
    20
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import lightning as L
import torch
from tensordict import TensorDict, TensorDictBase
from torch.utils.data import DataLoader, Dataset, DistributedSampler, get_worker_info

from swarmcast.core import keys
from swarmcast.core.config import from_mapping
from swarmcast.data.features import (
    EPISODE_KEYS,
    REPLAY_PREV_MEAN,
    REPLAY_PREV_VALID,
    FeatureConfig,
    add_prev_pred_noise,
    build_features,
    check_episodes,
    sample_index,
    sample_nbytes,
)
from swarmcast.data.manifest import DatasetError, read_manifest
from swarmcast.data.shards import load_episodes
from swarmcast.dmpc.kkt import target_qp_inputs
from swarmcast.dmpc.problem import DMPCConfig

# What the KKT loss reads besides the features: j's state, pinned reference and start position.
KKT_EPISODE_KEYS = (keys.AGENT_VEL, keys.AGENT_REFERENCE, keys.AGENT_POS)


class PredictionSamples(Dataset):
    """Map-style dataset of predictor samples; ``__getitems__`` returns one TensorDict ``[b]``.

    Holds either pre-built ``features [B]`` or only ``episodes`` + ``index [B, 4]`` and builds per
    batch. ``augment`` adds the previous-plan noise to every fetched batch with a generator seeded
    from ``config.seed`` (in a worker: from the worker's per-epoch seed), so the noise is fresh
    each epoch and reproducible for a given seed.

    Example:
        >>> # ds = PredictionSamples(episodes, sample_index(episodes), FeatureConfig())
        >>> # ds.__getitems__([0, 1]).batch_size  -> torch.Size([2])
    """

    def __init__(
        self,
        episodes: TensorDictBase,
        index: torch.Tensor,
        config: FeatureConfig,
        features: TensorDictBase | None = None,
        augment: bool = False,
        kkt: bool = False,
    ) -> None:
        self.episodes, self.index, self.config = episodes, index, config
        self.features, self.augment, self.kkt = features, augment, kkt
        self._generator: torch.Generator | None = None
        self._generator_key: int | None = None

    def __len__(self) -> int:
        return int(self.index.shape[0])

    def _noise_generator(self) -> torch.Generator:
        info = get_worker_info()
        key = self.config.seed if info is None else int(info.seed) % 2**63
        if self._generator is None or self._generator_key != key:
            self._generator = torch.Generator().manual_seed(key)
            self._generator_key = key
        return self._generator

    def __getitems__(self, indices: list[int]) -> TensorDict:
        rows = torch.as_tensor(indices, dtype=torch.int64)
        if self.features is not None:
            batch = self.features[rows]  # a copy: the noise below never touches the stored features
        else:
            batch = build_features(self.episodes, self.index[rows], self.config)
        if self.augment and REPLAY_PREV_MEAN not in self.episodes.keys(include_nested=True):
            add_prev_pred_noise(batch, self.config, self._noise_generator())
        if self.kkt:
            batch.set("kkt", kkt_entries(self.episodes, self.index[rows], self.config))
        return batch

    def __getitem__(self, i: int) -> TensorDict:
        return self.__getitems__([i])[0]


def kkt_entries(episodes: TensorDictBase, index: torch.Tensor, config: FeatureConfig) -> TensorDict:
    """What the KKT loss needs for primary samples ``index [b,4] = (s,k,i,j)`` (docs/predictors.md §4.1).

    - ``slots`` ``[b,K]``: the predictor inputs of j's neighbours ``N_j(k)`` as observed by i
      (invalid slots repeat j and are ignored through ``slot_valid``)
    - ``slot_valid``, ``slot_is_ego`` ``[b,K]`` bool; ``ego_plan`` ``[b,P,3]`` (i knows its own plan)
    - ``qp``: target j's DMPC QP inputs at k (``swarmcast.dmpc.kkt.target_qp_inputs``) without neighbour plans
    """

    inputs, nbrs = target_qp_inputs(episodes, index)
    b, K = nbrs.shape
    valid = nbrs >= 0
    slot_index = index[:, None, :].expand(b, K, 4).clone()
    slot_index[..., 3] = torch.where(valid, nbrs, index[:, None, 3])
    slots = build_features(episodes, slot_index.reshape(b * K, 4), config).reshape(b, K)
    s, k, i = index[:, 0], index[:, 1], index[:, 2]
    qp = TensorDict({name: getattr(inputs, name) for name in (
        "pos", "vel", "reference", "own_plan", "neighbour_pos", "neighbour_vel", "neighbour_valid",
        "obstacle_center", "obstacle_axes", "goal")}, batch_size=[b])
    return TensorDict({
        "slots": slots, "slot_valid": valid, "slot_is_ego": nbrs == i[:, None],
        "ego_plan": episodes[keys.AGENT_PLAN][s, k, i].to(torch.float64), "qp": qp,
    }, batch_size=[b])


def collate_samples(batch: TensorDictBase | list[TensorDictBase]) -> TensorDictBase:
    """DataLoader collate: a batch from ``__getitems__`` passes through; single samples are stacked."""
    if isinstance(batch, TensorDictBase):
        return batch
    return torch.stack(list(batch), dim=0)


@dataclasses.dataclass
class SplitSummary:
    """What ``setup`` selected: scenarios (rows of the loaded split) and sample counts."""

    train_scenarios: list[int]
    val_scenarios: list[int]
    test_source: str
    samples: dict[str, int]
    available: dict[str, int]
    prebuilt: bool
    sample_bytes: int


class PredictionDataModule(L.LightningDataModule):
    """Train/val/test/predict loaders of §1 feature TensorDicts from a ``swarmcast simulate`` dataset.

    Batches are TensorDicts ``[b]`` with the keys of :func:`swarmcast.data.features.build_features`.
    The validation split (and a test split drawn from it) also carries what the attached model's
    calibration asks for (``feature_needs()``, e.g. ``message_ages`` for a per-age message covariance).

    Args:
        dataset: dataset folder written by ``swarmcast simulate``.
        batch_size: samples per batch.
        val_fraction: share of the train split's scenarios held out for validation (by scenario,
            deterministic in ``seed``; at least one scenario each way when > 0).
        successful_only: keep only episodes flagged ``("episode","success")`` (the paper trains on
            successful episodes only); applies to the test split too.
        max_samples: cap on training samples (a deterministic random subset); val and test keep
            the same fraction of theirs. ``None`` keeps all.
        features: :class:`FeatureConfig` or a mapping of its fields; ``history``/``horizon`` left
            out default to ``expected_history``/``expected_horizon``.
        expected_horizon: plan samples P the model predicts; a dataset with another P is refused.
        expected_history: history steps H the model reads; must equal ``features.history``.
        expected_max_agents: padded drone count N the model expects (``None``: any N ≤
            ``features.max_swarm + 1``).
        seed: seed of the scenario split, the subsample and the shuffling.
        num_workers: DataLoader worker processes.
        prebuild_max_bytes: pre-build all selected features at ``setup`` if they take at most this
            many bytes, else build every batch from the index.
        kkt: add the ``("kkt", ...)`` entries the KKT loss needs to every batch (:func:`kkt_entries`).
    """

    def __init__(
        self,
        dataset: str,
        batch_size: int = 256,
        val_fraction: float = 0.2,
        successful_only: bool = True,
        max_samples: int | None = None,
        features: FeatureConfig | dict[str, Any] | None = None,
        expected_horizon: int = 16,
        expected_history: int = 20,
        expected_max_agents: int | None = None,
        seed: int = 0,
        num_workers: int = 0,
        prebuild_max_bytes: int = 4 * 2**30,
        kkt: bool = False,
    ) -> None:
        super().__init__()
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        if not 0.0 <= val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
        if max_samples is not None and max_samples < 1:
            raise ValueError(f"max_samples must be >= 1 or null, got {max_samples}")
        if num_workers < 0:
            raise ValueError(f"num_workers must be >= 0, got {num_workers}")
        self.dataset = str(dataset)
        self.batch_size, self.val_fraction, self.successful_only = batch_size, val_fraction, successful_only
        self.max_samples, self.seed, self.num_workers = max_samples, seed, num_workers
        self.expected_horizon, self.expected_history = expected_horizon, expected_history
        self.expected_max_agents, self.prebuild_max_bytes = expected_max_agents, prebuild_max_bytes
        self.kkt = kkt
        self.features = self._feature_config(features)
        self.save_hyperparameters(ignore=["features"])
        self.hparams["features"] = dataclasses.asdict(self.features)  # plain mapping: YAML/MLflow friendly
        self.summary: SplitSummary | None = None
        self.manifest: dict[str, Any] | None = None
        self._sets: dict[str, PredictionSamples] = {}

    def _feature_config(self, features: FeatureConfig | dict[str, Any] | None) -> FeatureConfig:
        if isinstance(features, FeatureConfig):
            cfg = features
        else:
            given = dict(features or {})
            given.setdefault("history", self.expected_history)
            given.setdefault("horizon", self.expected_horizon)
            cfg = from_mapping(FeatureConfig, given, where="features")
        if cfg.history != self.expected_history:
            raise ValueError(f"features.history = {cfg.history} but expected_history = "
                             f"{self.expected_history}; set both to the history the model reads")
        if cfg.horizon != self.expected_horizon:
            raise ValueError(f"features.horizon = {cfg.horizon} but expected_horizon = "
                             f"{self.expected_horizon}; set both to the horizon the model predicts")
        return cfg

    # --- setup -------------------------------------------------------------------------------------

    def _load(self, split: str) -> TensorDict:
        episodes = load_episodes(self.dataset, split, successful_only=self.successful_only)
        extra = KKT_EPISODE_KEYS if self.kkt else (keys.AGENT_POS,)  # AGENT_POS: the replay's hover start
        return episodes.select(*EPISODE_KEYS, *extra, keys.SCENARIO_SEED).to_tensordict()

    def _check(self, manifest: dict[str, Any], episodes: TensorDictBase) -> None:
        root = self.dataset
        dt = manifest.get("config", {}).get("model", {}).get("dt")
        if dt is not None and not math.isclose(float(dt), self.features.dt, rel_tol=1e-9):
            raise DatasetError(f"dataset {root} was simulated with model.dt = {dt} s but features.dt = "
                               f"{self.features.dt} s; set features.dt: {dt} or simulate with model.dt = "
                               f"{self.features.dt}")
        P = episodes.get(keys.AGENT_PLAN).shape[-2]
        if P != self.expected_horizon:
            raise DatasetError(f"dataset {root} has plans of horizon P = {P} but expected_horizon = "
                               f"{self.expected_horizon}; use a dataset simulated with P = "
                               f"{self.expected_horizon} or set expected_horizon (and the model's horizon) "
                               f"to {P}")
        N = episodes.get(keys.AGENT_MASK).shape[1]
        if self.expected_max_agents is not None and N != self.expected_max_agents:
            raise DatasetError(f"dataset {root} pads swarms to N = {N} drones but expected_max_agents = "
                               f"{self.expected_max_agents}; use a dataset with scenario.max_agents = "
                               f"{self.expected_max_agents} or set expected_max_agents: {N}")
        try:
            check_episodes(episodes, self.features)
        except ValueError as err:
            raise DatasetError(f"dataset {root}: {err}") from err

    def _split_scenarios(self, n: int) -> tuple[list[int], list[int]]:
        if self.val_fraction == 0:
            return list(range(n)), []
        if n < 2:
            raise DatasetError(f"dataset {self.dataset} has {n} usable train scenario(s); a validation "
                               "split by scenario needs >= 2: simulate more scenarios, set successful_only: "
                               "false, or set val_fraction: 0")
        n_val = min(max(1, round(self.val_fraction * n)), n - 1)
        perm = torch.randperm(n, generator=torch.Generator().manual_seed(self.seed)).tolist()
        return sorted(perm[n_val:]), sorted(perm[:n_val])

    def _subsample(self, index: torch.Tensor, fraction: float, salt: int) -> torch.Tensor:
        keep = min(index.shape[0], math.ceil(fraction * index.shape[0]))
        if keep >= index.shape[0]:
            return index
        gen = torch.Generator().manual_seed(self.seed * 1000 + salt)
        pick = torch.randperm(index.shape[0], generator=gen)[:keep].sort().values  # sorted: locality
        return index[pick]

    def setup(self, stage: str | None = None) -> None:
        """Load, check, split and (if it fits) pre-build; idempotent across stages."""
        if self._sets:
            return
        manifest = read_manifest(self.dataset)
        self.manifest = manifest
        train_eps = self._load("train")
        if train_eps.batch_size[0] == 0:
            which = "successful " if self.successful_only else ""
            raise DatasetError(f"dataset {self.dataset} has no {which}episodes in its train split; simulate "
                               "more or longer episodes (the swarm needs ~150 steps to reach the goal) or "
                               "set successful_only: false")
        self._check(manifest, train_eps)
        train_ids, val_ids = self._split_scenarios(train_eps.batch_size[0])
        none = torch.zeros(0, 4, dtype=torch.int64)
        indices = {"train": sample_index(train_eps, scenarios=train_ids),
                   "val": sample_index(train_eps, scenarios=val_ids) if val_ids else none}
        # Shallow views (shared tensors, own keys): a replay of one split's inputs stays in that split.
        sources: dict[str, TensorDictBase] = {"train": train_eps, "val": train_eps.copy()}
        test_source = "val"
        if int(manifest.get("shards", {}).get("test", 0) or 0) > 0:
            test_eps = self._load("test")
            if test_eps.batch_size[0] > 0:
                self._check(manifest, test_eps)
                sources["test"], indices["test"], test_source = test_eps, sample_index(test_eps), "test"
        if test_source == "val":
            sources["test"], indices["test"] = sources["val"], indices["val"]
        available = {name: int(idx.shape[0]) for name, idx in indices.items()}
        if self.max_samples is not None and available["train"] > 0:
            fraction = min(1.0, self.max_samples / available["train"])
            indices = {name: self._subsample(idx, fraction, salt)
                       for salt, (name, idx) in enumerate(indices.items())}
        per_sample = sample_nbytes(train_eps, self.features)
        distinct = [n for n in ("train", "val", "test") if n != "test" or test_source == "test"]
        total = per_sample * sum(int(indices[n].shape[0]) for n in distinct)
        prebuilt = total <= self.prebuild_max_bytes
        val_config = self._validation_features()
        for name in ("train", "val", "test"):
            config = val_config if name == "val" or (name == "test" and test_source == "val") else self.features
            if name == "test" and test_source == "val":
                features = self._sets["val"].features
            else:
                features = build_features(sources[name], indices[name], config) if prebuilt else None
            self._sets[name] = PredictionSamples(sources[name], indices[name], config, features,
                                                 augment=name == "train", kkt=self.kkt)
        counts = {n: len(s) for n, s in self._sets.items()}
        self.summary = SplitSummary(train_ids, val_ids, test_source, counts, available, prebuilt, per_sample)

    def _validation_features(self) -> FeatureConfig:
        """``features`` plus what the attached model's calibration asks of the validation batches
        (``PredictionTask.feature_needs``: the aged messages of a per-age message covariance)."""
        module = getattr(self.trainer, "lightning_module", None) if self.trainer is not None else None
        needs = getattr(module, "feature_needs", None)
        ages = int((needs() if callable(needs) else {}).get("message_ages", 0))
        if ages <= self.features.message_ages:
            return self.features
        return dataclasses.replace(self.features, message_ages=ages)

    # --- loaders -----------------------------------------------------------------------------------

    def _loader(self, name: str, shuffle: bool) -> DataLoader:
        """One process: the whole split. Several ranks: training shards with a (padded)
        ``DistributedSampler``; evaluation shards without padding (rank r takes samples r, r + world,
        …), so gathered epoch metrics equal one process's."""
        if not self._sets:
            raise RuntimeError("call setup() before asking for a dataloader (the Trainer does it for you)")
        dataset = self._sets[name]
        trainer = self.trainer
        world = trainer.world_size if trainer is not None else 1
        if world > 1:

            rank = trainer.global_rank
            sampler = (DistributedSampler(dataset, num_replicas=world, rank=rank, shuffle=True, seed=self.seed)
                       if shuffle else list(range(rank, len(dataset), world)))
            return DataLoader(dataset, batch_size=self.batch_size, sampler=sampler, collate_fn=collate_samples,
                              num_workers=self.num_workers, persistent_workers=False)
        return DataLoader(
            dataset, batch_size=self.batch_size, shuffle=shuffle, collate_fn=collate_samples,
            num_workers=self.num_workers, persistent_workers=False,
            generator=torch.Generator().manual_seed(self.seed) if shuffle else None,
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", shuffle=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", shuffle=False)

    def predict_dataloader(self) -> DataLoader:
        return self._loader("test", shuffle=False)

    def replay_previous_predictions(self, replay: Any, splits: tuple[str, ...] = ("train", "val")) -> None:
        """Replace the ``("prev_pred", ·)`` inputs of ``splits`` by a predictor's own previous
        predictions. ``replay(episodes) -> TensorDict`` computes them for a subset of episodes
        (``("replay","prev_mean"|"prev_valid")``, e.g. :func:`swarmcast.predictors.replay.replay_previous_predictions`
        bound to a predictor); only the scenarios the split samples are replayed, and pre-built
        features are rebuilt. Each split has its own view of the episodes, so replaying one leaves
        the others' inputs alone."""
        if not self._sets:
            raise RuntimeError("call setup() before replaying previous predictions")
        for name in splits:
            ds = self._sets[name]
            if len(ds) == 0:
                continue
            rows = torch.unique(ds.index[:, 0])
            result = replay(ds.episodes[rows])
            for entry in (REPLAY_PREV_MEAN, REPLAY_PREV_VALID):
                full = torch.zeros(ds.episodes.batch_size[0], *result.get(entry).shape[1:],
                                   dtype=result.get(entry).dtype)
                full[rows] = result.get(entry)
                ds.episodes.set(entry, full)
            if ds.features is not None:
                rebuilt = build_features(ds.episodes, ds.index, self.features)
                for entry in (keys.PREV_PRED_MEAN, keys.PREV_PRED_VALID):
                    ds.features.set(entry, rebuilt.get(entry))

    @property
    def dataset_hash(self) -> str:
        """The dataset's config hash (its manifest), for run tags."""
        manifest = self.manifest or read_manifest(self.dataset)
        return str(manifest.get("config_hash", ""))

    def dmpc_config(self):
        """The dataset's DMPC problem (:class:`~swarmcast.dmpc.problem.DMPCConfig`): the KKT loss
        rebuilds the target's QP with the weights the data was simulated with."""

        manifest = self.manifest or read_manifest(self.dataset)
        return from_mapping(DMPCConfig, (manifest.get("config") or {}).get("dmpc") or {}, where="dmpc")

    def dataset_for(self, name: str) -> PredictionSamples:
        """The ``"train"``, ``"val"`` or ``"test"`` samples (after :meth:`setup`)."""
        if name not in self._sets:
            raise KeyError(f"no split {name!r} (call setup() first); have {sorted(self._sets)}")
        return self._sets[name]
