"""``MeasurementNoise``: Gaussian position noise on what drones sense (mocap-like, docs/dmpc.md §4 step 1).

One draw per drone per step, shared by all observers, from the scenario's own noise stream (so a
scenario's noise depends only on its seed, never on which scenarios share its batch)::

    reads   ("agents","pos") [S,N,3] m, ("scenario","seed") [S]
    writes  ("agents","pos_measured") [S,N,3] m = pos + N(0, sigma² I)

Velocities stay noise-free (docs/dmpc.md §9 A9): ``("agents","vel")`` is the env's true state and is
never modified by a transform.

Example:
    >>> from swarmcast_plugins.channels.measurement_noise import MeasurementNoise
    >>> MeasurementNoise(sigma=0.004).sigma
    0.004
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from swarmcast.core import keys
from swarmcast.core.contracts import Channel
from swarmcast.sim.scenario import noise_generator


class MeasurementNoise(Channel):
    """Additive white position noise with standard deviation ``sigma`` (m)."""

    def __init__(self, sigma: float = 0.004) -> None:
        super().__init__(in_keys=[keys.AGENT_POS, keys.SCENARIO_SEED], out_keys=[keys.AGENT_POS_MEASURED])
        if not sigma >= 0:
            raise ValueError(f"MeasurementNoise.sigma must be >= 0 (metres), got {sigma}")
        self.sigma = float(sigma)
        self._generators: list[torch.Generator] = []

    def _noise(self, shape: torch.Size, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
        draws = [torch.randn(shape[1:], generator=g, dtype=torch.float64) for g in self._generators]
        return torch.stack(draws).to(dtype=dtype, device=device)

    def _add_noise(self, td: TensorDictBase) -> TensorDictBase:
        pos = td[keys.AGENT_POS]
        if self.sigma > 0:
            td.set(keys.AGENT_POS_MEASURED, pos + self.sigma * self._noise(pos.shape, pos.dtype, pos.device))
        else:
            td.set(keys.AGENT_POS_MEASURED, pos.clone())
        return td

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        if not self._generators:
            self._generators = [noise_generator(int(s)) for s in next_tensordict[keys.SCENARIO_SEED]]
        return self._add_noise(next_tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        self._generators = [noise_generator(int(s)) for s in tensordict_reset[keys.SCENARIO_SEED]]
        return self._add_noise(tensordict_reset)
