"""Base classes every plugin kind derives from: ``Predictor``, ``Controller`` and ``Channel``.

- A **predictor** is a ``TensorDictModuleBase``: it reads its declared ``in_keys`` and writes
  ``("pred","mean")`` ``[S, N, K, P, 3]`` (and ``("pred","std")``) — each drone's prediction of its
  K neighbour slots' plans. The controller never knows which predictor produced them.
- A **controller** is a ``TensorDictModuleBase`` policy: it reads the observation and the
  predictions and writes the env's action keys (see :data:`CONTROLLER_OUT_KEYS`).
- A **channel** is a TorchRL ``Transform`` on the env's outputs: it reads what each drone broadcast
  (``("agents","prev_plan")``) and the sensed positions, and writes what each drone received per
  neighbour slot with its age (``("message", ...)``) and the neighbour ids. Sensing noise is a
  channel-kind transform too (``MeasurementNoise``); they compose with ``torchrl.envs.Compose``.

Plugins are registered through entry points (see :mod:`swarmcast.core.registry`); entry-point name =
class name = the YAML short ``class_path``.

Example:
    >>> from swarmcast.core.contracts import Predictor
    >>> issubclass(Predictor, object)
    True
"""

from __future__ import annotations

from tensordict.nn import TensorDictModuleBase
from torchrl.envs.transforms import Transform

from swarmcast.core import keys

CONTROLLER_OUT_KEYS = [
    keys.AGENT_PLAN,
    keys.AGENT_NEXT_REFERENCE,
    keys.AGENT_CONTROL_POINTS,
    keys.AGENT_QP_STATUS,
    keys.AGENT_FAIL_STREAK,
]


class Predictor(TensorDictModuleBase):
    """Predicts neighbours' plans. Subclasses set ``in_keys`` and implement ``forward(td) -> td``.

    Writes ``("pred","mean")`` ``[S, N, K, P, 3]`` (m, world frame) and ``("pred","std")`` (m).
    ``probabilistic`` says whether ``std`` is meaningful (deterministic ones write zeros).
    """

    probabilistic: bool = False
    out_keys = [keys.PRED_MEAN, keys.PRED_STD]


class Controller(TensorDictModuleBase):
    """Turns observations and predictions into the env's action (plans and pinned references)."""

    out_keys = list(CONTROLLER_OUT_KEYS)


class Channel(Transform):
    """A communication or sensing model applied to the env's outputs (reset and step)."""
