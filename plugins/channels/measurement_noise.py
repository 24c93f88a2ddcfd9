"""``MeasurementNoise``: Gaussian position noise on what drones sense (mocap-like, docs/dmpc.md §4 step 1).

Each drone's self-estimate and what every observer senses of every other drone::

    reads   ("agents","pos") [S,N,3] m, ("agents","mask") [S,N], ("scenario","seed") [S]
    writes  ("agents","pos_measured") [S,N,3] m = pos + N(0, sigma² I) (each drone's own estimate;
            its controller plans from it),
            ("agents","pos_observed") [S,N(observer),N,3] m: what observer i senses of drone j
            (diagonal = pos_measured; written only per observer with sigma > 0, else readers take
            pos_measured for every observer, swarmcast.sim.neighbours.observed_positions)

``per_observer=True`` (default, the paper's independent sensors): observer i's sensing of j is its
own draw, independent per (observer, target) pair and of j's self-estimate, so the noise does not
cancel between a sender's message origin and a receiver's view of it. ``per_observer=False`` (a
deviation, the behaviour before per-observer noise): one draw per drone per step, shared by every
observer (every observer's view is ``pos_measured``).

Draws come from the scenario's own noise stream (:func:`swarmcast.sim.scenario.noise_generator`), so a
scenario's noise depends only on its seed, never on which scenarios share its batch. Per observer,
scenario s draws ``n × 3`` self-estimates then ``n × n × 3`` views per step over its ``n`` real
drones (padding gets no noise); common-mode, ``N × 3`` per step (its padded size, as before).

Velocities stay noise-free (docs/dmpc.md §9 A9): ``("agents","vel")`` is the env's true state and is
never modified by a transform.

Example:
    >>> from swarmcast_plugins.channels.measurement_noise import MeasurementNoise
    >>> MeasurementNoise(sigma=0.004).sigma, MeasurementNoise().per_observer
    (0.004, True)
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded

from swarmcast.core import keys
from swarmcast.core.contracts import Channel
from swarmcast.sim.scenario import noise_generator


class MeasurementNoise(Channel):
    """Additive white position noise with standard deviation ``sigma`` (m), per observer by default."""

    def __init__(self, sigma: float = 0.004, per_observer: bool = True) -> None:
        if not sigma >= 0:
            raise ValueError(f"MeasurementNoise.sigma must be >= 0 (metres), got {sigma}")
        views = [keys.AGENT_POS_OBSERVED] if per_observer and sigma > 0 else []  # see writes_views
        super().__init__(in_keys=[keys.AGENT_POS, keys.AGENT_MASK, keys.SCENARIO_SEED],
                         out_keys=[keys.AGENT_POS_MEASURED, *views])
        self.sigma = float(sigma)
        self.per_observer = bool(per_observer)
        self._generators: list[torch.Generator] = []

    def _common(self, pos: torch.Tensor) -> torch.Tensor:
        draws = [torch.randn(pos.shape[1:], generator=g, dtype=torch.float64) for g in self._generators]
        return torch.stack(draws).to(dtype=pos.dtype, device=pos.device)

    def _per_observer(self, pos: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(self [S,N,3], views [S,N,N,3])`` unit noise; scenario s draws ``3n + 3n²`` numbers."""
        S, N, _ = pos.shape
        own = torch.zeros(S, N, 3, dtype=torch.float64)
        views = torch.zeros(S, N, N, 3, dtype=torch.float64)
        cpu_mask = mask.cpu()
        for s, generator in enumerate(self._generators):
            real = cpu_mask[s].nonzero().squeeze(-1)
            n = int(real.numel())
            if n:
                own[s, real] = torch.randn(n, 3, generator=generator, dtype=torch.float64)
                views[s, real[:, None], real[None, :]] = torch.randn(n, n, 3, generator=generator,
                                                                     dtype=torch.float64)
        eye = torch.eye(N, dtype=torch.bool)[None, :, :, None]
        views = torch.where(eye, own[:, None], views)  # the diagonal is the self-estimate
        return own.to(dtype=pos.dtype, device=pos.device), views.to(dtype=pos.dtype, device=pos.device)

    def _add_noise(self, td: TensorDictBase) -> TensorDictBase:
        pos = td[keys.AGENT_POS]
        if self.writes_views:
            own, views = self._per_observer(pos, td[keys.AGENT_MASK])
            td.set(keys.AGENT_POS_MEASURED, pos + self.sigma * own)
            td.set(keys.AGENT_POS_OBSERVED, pos[:, None] + self.sigma * views)
            return td
        measured = pos + self.sigma * self._common(pos) if self.sigma > 0 else pos.clone()
        td.set(keys.AGENT_POS_MEASURED, measured)
        return td

    @property
    def writes_views(self) -> bool:
        """Whether ``("agents","pos_observed")`` is written: only when the views differ from the
        self-estimates (per observer, ``sigma > 0``); else readers take ``pos_measured`` for every
        observer (:func:`swarmcast.sim.neighbours.observed_positions`), which is the same and saves
        an ``[S,N,N,3]`` tensor per step in every rollout."""
        return self.per_observer and self.sigma > 0

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        if not self._generators:
            self._generators = [noise_generator(int(s)) for s in next_tensordict[keys.SCENARIO_SEED]]
        return self._add_noise(next_tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        self._generators = [noise_generator(int(s)) for s in tensordict_reset[keys.SCENARIO_SEED]]
        return self._add_noise(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        if not self.writes_views:
            return observation_spec
        S, N = observation_spec[keys.AGENT_POS].shape[:2]
        observation_spec["agents"]["pos_observed"] = Unbounded(shape=(S, N, N, 3), dtype=torch.float32,
                                                               device=observation_spec.device)
        return observation_spec
