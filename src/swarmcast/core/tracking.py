"""MLflow tracking on an explicit embedded sqlite store (the file store is disabled in mlflow 3.x).

``tracking_uri(settings)`` resolves ``sqlite:///<abs runs_dir>/mlflow.db`` unless a URI is given;
artifacts go to ``<runs_dir>/artifacts``. ``mlflow`` is imported only inside these functions.

Example:
    >>> from swarmcast.core.tracking import default_tracking_uri
    >>> default_tracking_uri("/tmp/runs")
    'sqlite:////tmp/runs/mlflow.db'
"""

from __future__ import annotations

import contextlib
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any


def default_tracking_uri(runs_dir: str | Path = "runs") -> str:
    return f"sqlite:///{Path(runs_dir).resolve() / 'mlflow.db'}"


def git_sha() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=5,
                             cwd=Path(__file__).resolve().parent)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def flatten(mapping: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}} -> {"a.b": 1}`` for MLflow params."""
    out: dict[str, Any] = {}
    for k, v in mapping.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v:
            out.update(flatten(v, f"{key}."))
        else:
            out[key] = v
    return out


@contextlib.contextmanager
def mlflow_run(
    uri: str | None, runs_dir: str | Path, experiment: str, run_name: str | None, tags: dict[str, str]
) -> Iterator[Any]:
    """Start an MLflow run on the explicit store; yields the ``mlflow`` module (run active)."""
    import mlflow

    runs = Path(runs_dir).resolve()
    runs.mkdir(parents=True, exist_ok=True)
    resolved = uri or default_tracking_uri(runs)
    mlflow.set_tracking_uri(resolved)
    if mlflow.get_experiment_by_name(experiment) is None:
        artifacts = (runs / "artifacts").as_uri() if resolved.startswith("sqlite") else None
        mlflow.create_experiment(experiment, artifact_location=artifacts)
    mlflow.set_experiment(experiment)
    with mlflow.start_run(run_name=run_name, tags={"git_sha": git_sha(), **tags}):
        yield mlflow


def log_figure(mlflow: Any, figure: Any, name: str, also_to: Path | None = None) -> None:
    """Log a matplotlib figure as an artifact (and save a copy under ``also_to``)."""
    import matplotlib.pyplot as plt

    mlflow.log_figure(figure, name)
    if also_to is not None:
        also_to.mkdir(parents=True, exist_ok=True)
        figure.savefig(also_to / Path(name).name, dpi=120, bbox_inches="tight")
    plt.close(figure)
