"""Experiment tracking behind one interface, two backends: MLflow (default, an explicit embedded
sqlite store ``sqlite:///<runs_dir>/mlflow.db``) and Weights & Biases (offline by default, the
``WANDB_MODE`` environment variable respected; ``pip install 'swarmcast[wandb]'``).

The backend is ``--tracker mlflow|wandb`` on the commands (or ``SWARMCAST_TRACKER``). Every command
that produces results opens a run through :func:`tracked_run` (simulate, a sweep's parent, resumed
sweep cells) or a Lightning logger from :func:`lightning_logger` (fit, test, each sweep cell) and
tags it the same way on both backends (:func:`tag_logger`). W&B runs keep our tags in their config
and in ``swarmcast-tags.json`` next to the run's files; a sweep is a W&B *group*, each cell a *job
type*. Tables never depend on the tracker (they read the sweeps' own records).

Example:
    >>> from swarmcast.core.tracking import default_tracking_uri, tracker_backend
    >>> default_tracking_uri("/tmp/runs")
    'sqlite:////tmp/runs/mlflow.db'
    >>> tracker_backend("mlflow")
    'mlflow'
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Literal

import matplotlib.pyplot as plt
from lightning.pytorch.loggers import MLFlowLogger, WandbLogger
from mlflow.entities import Metric

from swarmcast.core.config import ConfigError
from swarmcast.core.files import atomic_save_figure, atomic_write_text
from swarmcast.core.registry import instantiate
from swarmcast.core.signals import was_interrupted
from swarmcast.core.store import StoreClient, prepare_store, process_tags, reap_orphans

Backend = Literal["mlflow", "wandb"]
RunStatus = Literal["FINISHED", "FAILED", "KILLED"]
TRACKERS: tuple[str, ...] = ("mlflow", "wandb")
TRACKER_ENV = "SWARMCAST_TRACKER"
WANDB_PROJECT = "swarmcast"
TAGS_FILE = "swarmcast-tags.json"
MLFLOW_LOGGER = "swarmcast.core.tracking.StoreMLFlowLogger"
LIGHTNING_MLFLOW_LOGGERS = ("MLFlowLogger", "lightning.pytorch.loggers.MLFlowLogger",
                            "lightning.pytorch.loggers.mlflow.MLFlowLogger", "pytorch_lightning.loggers.MLFlowLogger")


def default_tracking_uri(runs_dir: str | Path = "runs") -> str:
    return f"sqlite:///{Path(runs_dir).resolve() / 'mlflow.db'}"


def git_sha() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=5,
                             cwd=Path(__file__).resolve().parent)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def git_commit() -> str:
    """The checked-out commit with a ``-dirty`` suffix when the work tree has changes
    (``git describe --always --dirty``), ``"unknown"`` outside a git checkout."""
    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty", "--abbrev=7", "--exclude=*"],
                             capture_output=True, text=True, timeout=5, cwd=Path(__file__).resolve().parent)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def flatten(mapping: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}} -> {"a.b": 1}`` for run parameters."""
    out: dict[str, Any] = {}
    for k, v in mapping.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v:
            out.update(flatten(v, f"{key}."))
        else:
            out[key] = v
    return out


def set_tracker(name: str | None) -> None:
    """Choose the backend for this process and its children (``None`` keeps the current one)."""
    if name is not None:
        os.environ[TRACKER_ENV] = tracker_backend(name)


def tracker_backend(name: str | None = None) -> Backend:
    """The backend to use (``name``, else ``SWARMCAST_TRACKER``, else mlflow), checked to be installed."""
    chosen = (name or os.environ.get(TRACKER_ENV) or "mlflow").lower()
    if chosen not in TRACKERS:
        raise ConfigError(f"unknown tracker {chosen!r}; choose one of {', '.join(TRACKERS)} (--tracker or "
                          f"{TRACKER_ENV})")
    if chosen == "wandb":

        if importlib.util.find_spec("wandb") is None:
            raise ConfigError("the wandb tracker is not installed; install it with: pip install 'swarmcast[wandb]'")
    return chosen  # type: ignore[return-value]


def check_tracking_uri(uri: str | None) -> None:
    """Fail before any work if an MLflow server URI does not answer (file and sqlite stores always do)."""
    if not uri or not uri.startswith(("http://", "https://")):
        return

    try:
        urllib.request.urlopen(uri.rstrip("/") + "/health", timeout=5)  # a user-given URI
    except (urllib.error.URLError, OSError, ValueError) as err:
        raise ConfigError(f"the tracking URI {uri} does not answer ({err}); start the server, fix --tracking-uri, "
                          "or leave it out for the embedded sqlite store") from err


def _wandb_mode() -> str:
    return os.environ.get("WANDB_MODE", "offline")


def _clean(metrics: dict[str, float]) -> dict[str, float]:
    return {k: float(v) for k, v in metrics.items() if isinstance(v, int | float) and v == v and abs(v) != float("inf")}


class Run:
    """One tracked run (see :func:`tracked_run`); the same methods on both backends."""

    run_id: str = ""

    def set_tags(self, tags: dict[str, Any]) -> None: ...

    def log_params(self, params: dict[str, Any]) -> None: ...

    def log_metrics(self, metrics: dict[str, float], step: int | None = None) -> None: ...

    def log_dict(self, data: dict[str, Any], name: str) -> None: ...

    def log_figure(self, figure: Any, name: str) -> None: ...

    def log_artifact(self, path: str | Path, folder: str | None = None) -> None: ...

    def finish(self, status: RunStatus = "FINISHED") -> None: ...


class _MLflowRun(Run):
    def __init__(self, uri: str, runs_dir: Path, experiment: str, run_name: str | None, tags: dict[str, str]) -> None:
        artifacts = (runs_dir / "artifacts").as_uri() if uri.startswith("sqlite") else None
        exp_id = prepare_store(uri, experiment, artifacts)
        self.client = StoreClient(uri)
        self.run_id = self.client.create_run(exp_id, tags={**{k: str(v) for k, v in tags.items()}, **process_tags()},
                                             run_name=run_name).info.run_id
        reap_orphans(uri, exp_id, keep=self.run_id)

    def set_tags(self, tags: dict[str, Any]) -> None:
        for key, value in tags.items():
            self.client.set_tag(self.run_id, key, str(value))

    def log_params(self, params: dict[str, Any]) -> None:
        for key, value in params.items():
            self.client.log_param(self.run_id, key, str(value)[:500])

    def log_metrics(self, metrics: dict[str, float], step: int | None = None) -> None:
        now = int(time.time() * 1000)
        batch = [Metric(k, v, now, step or 0) for k, v in _clean(metrics).items()]
        if batch:
            self.client.log_batch(self.run_id, metrics=batch)

    def log_dict(self, data: dict[str, Any], name: str) -> None:
        self.client.log_dict(self.run_id, data, name)

    def log_figure(self, figure: Any, name: str) -> None:
        self.client.log_figure(self.run_id, figure, name)

    def log_artifact(self, path: str | Path, folder: str | None = None) -> None:
        self.client.log_artifact(self.run_id, str(path), folder)

    def finish(self, status: RunStatus = "FINISHED") -> None:
        self.client.set_terminated(self.run_id, status)


class _WandbRun(Run):
    def __init__(self, runs_dir: Path, experiment: str, run_name: str | None, tags: dict[str, str],
                 group: str | None, job_type: str | None) -> None:
        import wandb

        os.environ.setdefault("WANDB_SILENT", "true")
        self.run = wandb.init(project=WANDB_PROJECT, name=run_name, group=group, job_type=job_type or experiment,
                              config={k: str(v) for k, v in tags.items()}, dir=str(runs_dir), mode=_wandb_mode(),
                              reinit="create_new")
        self.run_id = self.run.id
        self._tags = dict(tags)
        self._write_tags()

    def _write_tags(self) -> None:
        path = Path(self.run.dir) / TAGS_FILE
        atomic_write_text(path, json.dumps({k: str(v) for k, v in self._tags.items()}, indent=1))

    def set_tags(self, tags: dict[str, Any]) -> None:
        self._tags.update(tags)
        self.run.config.update({k: str(v) for k, v in tags.items()}, allow_val_change=True)
        self._write_tags()

    def log_params(self, params: dict[str, Any]) -> None:
        self.run.config.update({f"param/{k}": str(v)[:500] for k, v in params.items()}, allow_val_change=True)

    def log_metrics(self, metrics: dict[str, float], step: int | None = None) -> None:
        clean = _clean(metrics)
        if clean:
            self.run.log(clean, step=step)
            self.run.summary.update(clean)

    def log_dict(self, data: dict[str, Any], name: str) -> None:
        path = Path(self.run.dir) / Path(name).name
        atomic_write_text(path, json.dumps(data, indent=1, default=str))

    def log_figure(self, figure: Any, name: str) -> None:
        import wandb

        self.run.log({name.removesuffix(".png"): wandb.Image(figure)})

    def log_artifact(self, path: str | Path, folder: str | None = None) -> None:
        target = Path(self.run.dir) / (folder or "") / Path(path).name
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(path, target)

    def finish(self, status: RunStatus = "FINISHED") -> None:
        self.run.finish(exit_code={"FINISHED": 0, "FAILED": 1, "KILLED": 130}[status])


@contextlib.contextmanager
def tracked_run(runs_dir: str | Path, experiment: str, run_name: str | None, tags: dict[str, str], *,
                uri: str | None = None, group: str | None = None, job_type: str | None = None,
                backend: str | None = None) -> Iterator[Run]:
    """Open a run on the chosen backend (tagged with the git sha); it is marked ``KILLED`` if the block
    is interrupted (Ctrl-C, SIGTERM: :mod:`swarmcast.core.signals`) and ``FAILED`` if it raises."""
    chosen = tracker_backend(backend)
    runs = Path(runs_dir).resolve()
    runs.mkdir(parents=True, exist_ok=True)
    tags = {"git_sha": git_sha(), **tags}
    if chosen == "mlflow":
        check_tracking_uri(uri)
        run: Run = _MLflowRun(uri or default_tracking_uri(runs), runs, experiment, run_name, tags)
    else:
        run = _WandbRun(runs, experiment, run_name, tags, group, job_type)
    try:
        yield run
    except BaseException as error:
        with contextlib.suppress(Exception):  # the stop or the error goes on; the next process reaps the run
            run.finish("KILLED" if was_interrupted(error) else "FAILED")
        raise
    run.finish()


class StoreMLFlowLogger(MLFlowLogger):
    """Lightning's ``MLFlowLogger`` on a :class:`swarmcast.core.store.StoreClient` (locked writes
    retried), whose run ends ``KILLED`` when Lightning finalises it for a Ctrl-C or SIGTERM (not
    ``FAILED``), and whose closing never raises while a stop or an error is unwinding."""

    @property
    def _mlflow_client(self) -> StoreClient:
        return self._store_client

    @_mlflow_client.setter
    def _mlflow_client(self, client: Any) -> None:  # Lightning's __init__ sets its own client
        self._store_client = client if isinstance(client, StoreClient) else StoreClient(self._tracking_uri)

    def finalize(self, status: str = "success") -> None:
        unwinding = sys.exc_info()[1]  # Lightning finalises inside its handler of the stop or error
        if status == "failed" and unwinding is not None and was_interrupted(unwinding):
            status = "KILLED"
        try:
            super().finalize(status)
        except Exception:
            if unwinding is None:
                raise


def logger_spec(runs_dir: str | Path, experiment: str, run_name: str | None = None,
                backend: str | None = None) -> dict[str, Any]:
    """The Lightning logger of the ``fit``/``test`` commands as a ``{class_path, init_args}`` default."""
    runs = Path(runs_dir).resolve()
    if tracker_backend(backend) == "wandb":
        os.environ.setdefault("WANDB_SILENT", "true")
        args: dict[str, Any] = {"project": WANDB_PROJECT, "save_dir": str(runs), "offline": _wandb_mode() == "offline",
                                "job_type": experiment}
        if run_name:
            args["name"] = run_name
        return {"class_path": "lightning.pytorch.loggers.WandbLogger", "init_args": args}
    args = {"experiment_name": experiment, "tracking_uri": default_tracking_uri(runs),
            "artifact_location": (runs / "artifacts").as_uri(), "log_model": False}
    if run_name:
        args["run_name"] = run_name
    return {"class_path": MLFLOW_LOGGER, "init_args": args}


def lightning_logger(runs_dir: str | Path, experiment: str, run_name: str, tags: dict[str, str], *,
                     group: str | None = None, job_type: str | None = None, backend: str | None = None) -> Any:
    """A Lightning logger on the chosen backend, opened with ``tags`` (a sweep cell's)."""
    spec = logger_spec(runs_dir, experiment, run_name, backend)
    if spec["class_path"].endswith("WandbLogger"):

        # Our own run (several may be open: the sweep's and a cell's), handed to Lightning's logger.
        run = _WandbRun(Path(runs_dir).resolve(), experiment, run_name, {"git_sha": git_sha(), **tags}, group,
                        job_type)
        return WandbLogger(experiment=run.run, save_dir=str(Path(runs_dir).resolve()))

    prepare_logger_store(spec["init_args"])
    init_args = {**spec["init_args"], "tags": {**{k: str(v) for k, v in tags.items()}, **process_tags()}}
    return instantiate({"class_path": spec["class_path"], "init_args": init_args}, None, where="tracking logger")


def prepare_logger_store(init_args: Any) -> None:
    """Before a Lightning ``MLFlowLogger`` opens its run: a server URI checked to answer
    (:func:`check_tracking_uri`), the store's schema and the experiment made race-free, and the
    experiment's orphaned runs marked ``KILLED`` (:mod:`swarmcast.core.store`)."""

    def get(key: str) -> Any:
        try:
            return init_args[key] if key in init_args else None
        except (TypeError, KeyError):
            return getattr(init_args, key, None)

    uri = get("tracking_uri") or os.environ.get("MLFLOW_TRACKING_URI")
    experiment = get("experiment_name") or "lightning_logs"
    check_tracking_uri(str(uri) if uri else None)  # a server that does not answer: one line, before any work
    if not uri or not str(uri).startswith("sqlite"):
        return
    exp_id = prepare_store(str(uri), experiment, get("artifact_location"))
    reap_orphans(str(uri), exp_id)


def tag_logger(logger: Any, tags: dict[str, Any]) -> None:
    """Set run tags on a Lightning logger of either backend (W&B: config and ``swarmcast-tags.json``)."""
    if logger is None:
        return
    experiment = getattr(logger, "experiment", None)
    run_id = getattr(logger, "run_id", None)
    if run_id is not None and hasattr(experiment, "set_tag"):  # MLflow
        for key, value in tags.items():
            experiment.set_tag(run_id, key, str(value))
    elif experiment is not None and hasattr(experiment, "config"):  # W&B
        experiment.config.update({k: str(v) for k, v in tags.items()}, allow_val_change=True)
        path = Path(experiment.dir) / TAGS_FILE
        known = json.loads(path.read_text()) if path.is_file() else {}
        atomic_write_text(path, json.dumps({**known, **{k: str(v) for k, v in tags.items()}}, indent=1))


def logger_figure(logger: Any, figure: Any, name: str) -> None:
    """Log a matplotlib figure to a Lightning logger of either backend (no-op for others)."""
    experiment = getattr(logger, "experiment", None)
    run_id = getattr(logger, "run_id", None)
    if run_id is not None and hasattr(experiment, "log_figure"):
        experiment.log_figure(run_id, figure, name)
    elif experiment is not None and hasattr(experiment, "log") and hasattr(experiment, "config"):
        import wandb

        experiment.log({name.removesuffix(".png"): wandb.Image(figure)})


def logger_text(logger: Any, text: str, name: str) -> None:
    """Store a text file (the resolved config) with a Lightning logger's run."""
    experiment = getattr(logger, "experiment", None)
    run_id = getattr(logger, "run_id", None)
    if run_id is not None and hasattr(experiment, "log_text"):
        experiment.log_text(run_id, text, name)
    elif experiment is not None and hasattr(experiment, "dir"):
        atomic_write_text(Path(experiment.dir) / Path(name).name, text)


def save_figure(run: Run, figure: Any, name: str, also_to: Path | None = None) -> None:
    """Log a matplotlib figure to a run (and save a copy under ``also_to``), then close it."""

    run.log_figure(figure, name)
    if also_to is not None:
        also_to.mkdir(parents=True, exist_ok=True)
        atomic_save_figure(figure, also_to / Path(name).name, dpi=120, bbox_inches="tight")
    plt.close(figure)
