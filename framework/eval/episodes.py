"""A closed-loop cell's episode storage: one file per finished episode, ``<output_dir>/episodes/<seed>.pt``
(metrics, per-step distances, positions and per-step prediction-error sums), written atomically, so an
interrupted evaluation resumes where it stopped; a damaged file is moved aside (never deleted) and its
episode simulated again. Also the cell's JSON stamps (``cell.json``, ``summary.json``).

Example:
    >>> from pathlib import Path
    >>> from swarmcast.eval.episodes import episode_path
    >>> episode_path(Path("runs/eval/x"), 7).as_posix()
    'runs/eval/x/episodes/7.pt'
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch

from swarmcast.core.files import atomic_torch_save, set_aside
from swarmcast.data.manifest import DatasetError


def episode_path(out_dir: Path, seed: int) -> Path:
    """Where the episode of ``seed`` is stored."""
    return out_dir / "episodes" / f"{seed}.pt"


def write_episode(out_dir: Path, seed: int, record: dict[str, Any]) -> None:
    """Store one finished episode's record (atomically: a kill leaves the old file or none)."""
    atomic_torch_save(record, episode_path(out_dir, seed))


def episode_done(out_dir: Path, seed: int) -> bool:
    """Whether ``seed``'s episode file exists and loads; a damaged one (e.g. truncated by a kill) is
    moved aside (``<seed>.pt.damaged-<time>``, never deleted), so the episode is simulated again."""
    path = episode_path(out_dir, seed)
    if not path.is_file():
        return False
    try:
        record = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # truncated or garbage: torch raises several kinds
        moved = set_aside(path)
        print(f"{path} is not a readable episode ({type(err).__name__}); moved aside to {moved.name}; "
              "simulating it again", flush=True)
        return False
    if not isinstance(record, dict) or "metrics" not in record:
        moved = set_aside(path)
        print(f"{path} is not an episode record; moved aside to {moved.name}; simulating it again", flush=True)
        return False
    return True


def load_records(out_dir: Path, seeds: list[int]) -> list[dict[str, Any]]:
    """Every episode record of ``seeds``; a missing one is an error, a damaged one is moved aside and named."""
    missing = [s for s in seeds if not episode_path(out_dir, s).is_file()]
    if missing:
        raise RuntimeError(f"episodes {missing[:5]} of {out_dir} were not simulated; rerun to finish them")
    records = []
    for seed in seeds:
        path = episode_path(out_dir, seed)
        try:
            records.append(torch.load(path, map_location="cpu", weights_only=True))
        except Exception as err:  # truncated or garbage: torch raises several kinds
            moved = set_aside(path)
            raise DatasetError(f"episode file {path} is damaged ({type(err).__name__}); moved aside to "
                               f"{moved.name}: rerun the same command to simulate it again") from err
    return records


def read_json_file(path: Path, then: str) -> dict[str, Any] | None:
    """The JSON mapping in ``path``, or None if it is missing or damaged (a damaged file is moved aside
    with a one-line notice ending in ``then``, what happens instead)."""
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        why = f"not valid JSON ({err})" if isinstance(err, json.JSONDecodeError) else "not text"
    else:
        if isinstance(data, dict):
            return data
        why = f"a JSON {type(data).__name__}, not a mapping"
    moved = set_aside(path)
    print(f"{path} is {why}; moved aside to {moved.name}; {then}", flush=True)
    return None


def jsonable(value: Any) -> Any:
    """``value`` with everything JSON cannot hold written as its ``str`` (for the cell stamp)."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, str | int | float | bool) or value is None:
        return value
    return str(value)
