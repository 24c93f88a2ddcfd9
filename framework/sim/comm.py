"""Message passing on the communication graph: the base every channel plugin builds on.

``MessageChannel`` is a TorchRL transform applied after sensing noise. Each step it selects each
drone's K nearest neighbours by sensed position, asks the subclass which directed links deliver
this step (:meth:`MessageChannel.delivered`), keeps per (receiver, sender) the latest plan received
and its age, and exposes them per neighbour slot::

    reads   ("agents","pos_measured") [S,N,3], ("agents","mask") [S,N],
            ("agents","prev_plan") [S,N,P,3] (what each drone broadcast at the end of last step)
    writes  ("agents","neighbours") [S,N,K] int64 (-1 padded),
            ("message","received") [S,N,K,P,3] m, ("message","age") [S,N,K] int64 steps since sent
            (1 = sent at the end of the previous step), ("message","valid") [S,N,K] bool

A message sent at the end of step k-1 has age 1 at step k; a stale one ages by one per step.
Step indices count from the reset (k = 0); at reset the initial (hover) plan counts as received
with age 1. Subclasses shape the link with three hooks, all optional:

- :meth:`MessageChannel.delivered` ``[S, N(receiver), N(sender)]`` bool: which broadcasts arrive;
- :meth:`MessageChannel.outgoing`: what arrives this step and how many extra steps old it is
  (default: last step's broadcast, 0 extra; ``None`` = nothing arrives);
- :meth:`MessageChannel.reset_state`: per-episode state (random streams, link states, queues).

Random channels draw from their own per-scenario stream (:func:`channel_generator`), so a
scenario's deliveries depend only on its seed, never on which scenarios share its batch.

Neighbour selection (``neighbour_rule``): ``nearest`` (default) is the paper's "nearest up to four
UAVs within a given range": the K nearest by sensed position within ``comm_range``
(:data:`COMM_RANGE` = 5 m by default, docs/dmpc.md §9); ``closest_approach`` ranks drones by their
constant-velocity closest approach within ``lookahead`` seconds (the compact regime's variant: in a
dense swarm a drone closing fast from the 5th rank otherwise enters the neighbour set too late to be
avoided under the 1 m/s² bound). A drone with no drone in range has no neighbour (its slots are
empty); that is allowed and counted by the metrics.

The four arguments ``n_neighbours, comm_range, neighbour_rule, lookahead`` are the channel's
*regime* (:func:`regime`): a dataset simulated in one regime can only be evaluated with channels of
the same regime.

Example:
    >>> from swarmcast.sim.comm import MessageChannel
    >>> MessageChannel(n_neighbours=4).n_neighbours
    4
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from typing import ClassVar, Literal

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Categorical, Composite, Unbounded

from swarmcast.core import keys
from swarmcast.core.contracts import Channel
from swarmcast.sim.neighbours import gather_agents, nearest_neighbours

_MAX_AGE = 10_000
#: Default communication range, m. Twice the cohesion radius r_coh = 2.5 m: a neighbour that drifts
#: past r_coh stays in range while the cohesion rows pull it back. Measured on the spread start (200
#: draws): a drone's 4th-nearest drone is 2.6 m away on average and within 5 m for 97.5 % of drones;
#: in the small dataset's episodes 0.01 % of drone-steps have fewer than 4 neighbours in range
#: (docs/dmpc.md §9).
COMM_RANGE = 5.0
#: The constructor arguments that make a channel's communication graph (see :func:`regime`).
REGIME_ARGS = ("n_neighbours", "comm_range", "neighbour_rule", "lookahead")
# Root spawn key of the channel streams under a scenario seed: far from the scenario's own streams
# (0, 1, 2 in swarmcast.sim.scenario), one child per channel name.
_CHANNEL_STREAM = zlib.crc32(b"swarmcast.channel")


def channel_generator(seed: int, name: str) -> torch.Generator:
    """The CPU random stream of channel ``name`` for scenario ``seed`` (independent of sensing noise).

    ``SeedSequence(seed, spawn_key=(crc32("swarmcast.channel"), crc32(name)))``: deterministic across
    processes (no salted ``hash``), distinct per name and from the geometry/starts/noise streams.
    """
    seed = int(seed)
    if seed < 0:
        raise ValueError(f"scenario seeds must be non-negative integers, got {seed}")
    key = (_CHANNEL_STREAM, zlib.crc32(name.encode()))
    state = np.random.SeedSequence(seed, spawn_key=key).generate_state(1, np.uint64)
    return torch.Generator().manual_seed(int(state[0]))


def link_uniforms(generators: Sequence[torch.Generator], mask: torch.Tensor, draws: int = 1) -> torch.Tensor:
    """``[S, draws, N, N]`` float64 U[0,1) per directed link among real drones (padding gets 1.0).

    Scenario ``s`` draws ``draws × n_s × n_s`` numbers from ``generators[s]`` (``n_s`` = its real
    drones), so its pattern depends neither on the batch nor on the padded size ``N``.
    """
    S, N = mask.shape
    out = torch.ones(S, draws, N, N, dtype=torch.float64)
    cpu_mask = mask.cpu()
    for s, generator in enumerate(generators):
        real = cpu_mask[s].nonzero().squeeze(-1)
        n = int(real.numel())
        if n:
            u = torch.rand(draws, n, n, generator=generator, dtype=torch.float64)
            out[s, :, real[:, None], real[None, :]] = u
    return out.to(mask.device)


class MessageChannel(Channel):
    """Perfect delivery on the K-nearest graph; subclasses override :meth:`delivered`.

    Subclasses that read more keys (e.g. ``("scenario","seed")``) list them in ``extra_in_keys``.
    """

    extra_in_keys: ClassVar[tuple[NestedKey, ...]] = ()

    def __init__(
        self,
        n_neighbours: int = 4,
        comm_range: float = COMM_RANGE,
        neighbour_rule: Literal["nearest", "closest_approach"] = "nearest",
        lookahead: float = 1.6,
    ) -> None:
        super().__init__(in_keys=[keys.AGENT_POS_MEASURED, keys.AGENT_VEL, keys.AGENT_MASK, keys.AGENT_PREV_PLAN,
                                  *self.extra_in_keys],
                         out_keys=[keys.AGENT_NEIGHBOURS, keys.MSG_RECEIVED, keys.MSG_AGE, keys.MSG_VALID])
        if n_neighbours < 0:
            raise ValueError(f"n_neighbours must be >= 0, got {n_neighbours}")
        if not comm_range > 0:
            raise ValueError(f"comm_range must be > 0 (inf for unlimited), got {comm_range}")
        if neighbour_rule not in ("nearest", "closest_approach"):
            raise ValueError(f"neighbour_rule must be 'nearest' or 'closest_approach', got {neighbour_rule!r}")
        if lookahead < 0:
            raise ValueError(f"lookahead must be >= 0 seconds, got {lookahead}")
        self.n_neighbours = n_neighbours
        self.comm_range = comm_range
        self.neighbour_rule = neighbour_rule
        self.lookahead = lookahead
        self._buffer: torch.Tensor | None = None  # [S,N,N,P,3] latest plan i received from j
        self._age: torch.Tensor | None = None  # [S,N,N] int64 steps since that plan was sent
        self._step_index = 0

    def delivered(self, td: TensorDictBase, step_index: int) -> torch.Tensor:
        """``[S, N(receiver), N(sender)]`` bool: which broadcasts arrive this step (all, here)."""
        S, N = td[keys.AGENT_MASK].shape
        return torch.ones(S, N, N, dtype=torch.bool, device=td.device)

    def outgoing(self, td: TensorDictBase, step_index: int) -> tuple[torch.Tensor, int] | None:
        """What can arrive this step: ``(plans [S, N(sender), P, 3], extra_age)`` or ``None`` (nothing).

        A plan that arrives gets age ``1 + extra_age``. Default: last step's broadcast, fresh.
        """
        return td[keys.AGENT_PREV_PLAN], 0

    def reset_state(self, td: TensorDictBase) -> None:
        """Start an episode (called on reset with the reset observation); no state here."""

    def _exchange(self, td: TensorDictBase, reset: bool) -> TensorDictBase:
        mask = td[keys.AGENT_MASK]
        sent = td[keys.AGENT_PREV_PLAN]
        S, N, P, _ = sent.shape
        if reset or self._buffer is None or self._buffer.shape[:2] != (S, N):
            self._step_index = 0
            # Everyone starts hovering and knows it: the initial plan counts as received.
            self._buffer = sent[:, None].expand(S, N, N, P, 3).clone()
            self._age = torch.ones(S, N, N, dtype=torch.int64, device=sent.device)
            self.reset_state(td)
        else:
            self._step_index += 1
            aged = (self._age + 1).clamp(max=_MAX_AGE)
            # delivered() runs every step (its random streams and link states advance uniformly).
            arrive = self.delivered(td, self._step_index) & mask[:, None, :] & mask[:, :, None]
            out = self.outgoing(td, self._step_index)
            if out is None:
                self._age = aged
            else:
                plans, extra_age = out
                self._buffer = torch.where(arrive[..., None, None], plans[:, None], self._buffer)
                self._age = torch.where(arrive, 1 + extra_age, aged)
        closest = self.neighbour_rule == "closest_approach"
        ids = nearest_neighbours(td[keys.AGENT_POS_MEASURED], mask, self.n_neighbours, self.comm_range,
                                 vel=td[keys.AGENT_VEL] if closest else None, lookahead=self.lookahead)
        valid = ids >= 0
        safe = ids.clamp_min(0)
        s_idx = torch.arange(S, device=ids.device)[:, None, None]
        r_idx = torch.arange(N, device=ids.device)[None, :, None]
        received = self._buffer[s_idx, r_idx, safe]  # [S,N,K,P,3]
        age = self._age[s_idx, r_idx, safe]
        td.set(keys.AGENT_NEIGHBOURS, ids)
        td.set(keys.MSG_RECEIVED, torch.where(valid[..., None, None], received, 0.0))
        td.set(keys.MSG_AGE, torch.where(valid, age, 0))
        td.set(keys.MSG_VALID, valid)
        return td

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._exchange(next_tensordict, reset=False)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._exchange(tensordict_reset, reset=True)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        S, N, P = observation_spec[keys.AGENT_PREV_PLAN].shape[:3]
        K, dev = self.n_neighbours, observation_spec.device
        agents = observation_spec["agents"]
        agents["neighbours"] = Bounded(-1, N - 1, shape=(S, N, K), dtype=torch.int64, device=dev)
        observation_spec["message"] = Composite(
            received=Unbounded(shape=(S, N, K, P, 3), dtype=torch.float32, device=dev),
            age=Bounded(0, _MAX_AGE, shape=(S, N, K), dtype=torch.int64, device=dev),
            valid=Categorical(2, shape=(S, N, K), dtype=torch.bool, device=dev),
            shape=(S,), device=dev,
        )
        return observation_spec


def regime(channel: object) -> dict[str, object] | None:
    """``{n_neighbours, comm_range, neighbour_rule, lookahead}`` of a :class:`MessageChannel`
    (``None`` for other transforms, e.g. the sensing model)."""
    if not isinstance(channel, MessageChannel):
        return None
    return {name: getattr(channel, name) for name in REGIME_ARGS}


def gather_neighbour_states(td: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
    """Sensed positions and velocities of each slot's neighbour: ``([S,N,K,3], [S,N,K,3])``."""
    ids = td[keys.AGENT_NEIGHBOURS]
    return gather_agents(td[keys.AGENT_POS_MEASURED], ids), gather_agents(td[keys.AGENT_VEL], ids)
