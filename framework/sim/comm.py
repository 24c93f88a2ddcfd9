"""Message passing on the communication graph: the base every channel plugin builds on.

``MessageChannel`` is a TorchRL transform applied after sensing noise. Each step it selects each
drone's K nearest neighbours by what that drone senses (:func:`swarmcast.sim.neighbours.observed_positions`),
asks the subclass which directed links deliver this step (:meth:`MessageChannel.delivered`), keeps
per (receiver, sender) the latest plan received and its age, and exposes them per neighbour slot::

    reads   ("agents","pos_measured") [S,N,3], ("agents","pos_observed") [S,N,N,3] (if present),
            ("agents","vel") [S,N,3], ("agents","mask") [S,N],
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

Delivery (``delivery``): ``graph`` (default, the paper: each UAV communicates with its nearest up to
four UAVs within range) delivers j's broadcast to i only if j was one of i's neighbours on the step
it was sent (the graph the broadcast went out on) and :meth:`~MessageChannel.delivered` lets it
through; when j leaves i's neighbour set the link is broken and i's message from j is dropped, so a
new neighbour has no message (``("message","valid")`` False) until one arrives on the link. At
reset the hover plan counts as received from the initial neighbours only. ``broadcast`` (a
deviation, the behaviour before graph delivery) lets every drone hear every broadcast at any
distance and keep it; a new neighbour then arrives with a message in hand.

Quantized plans (``bits``): the sender sends its plan as offsets from its own self-estimate when it
planned, each number :func:`swarmcast.sim.quantize.quantize`-d to ``bits`` bits over
``[-plan_limit, plan_limit]``, plus that position as 3 float32 numbers; the receiver re-anchors the
offsets on it (error at most ``plan_limit / 2**bits`` per number). :meth:`MessageChannel.message_bits`
and :attr:`MessageChannel.transmissions_per_step` give the bits per second per link.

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
the same regime. A dataset's manifest also records its ``delivery`` (:func:`recorded_regime`).

Example:
    >>> from swarmcast.sim.comm import MessageChannel
    >>> ch = MessageChannel(n_neighbours=4, bits=8)
    >>> ch.n_neighbours, ch.delivery, ch.message_bits(horizon=16)
    (4, 'graph', 480)
    >>> ch.link_bits_per_second(horizon=16, dt=0.2)
    2400.0
"""

from __future__ import annotations

import zlib
from collections import deque
from collections.abc import Sequence
from typing import ClassVar, Literal

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Categorical, Composite, Unbounded

from swarmcast.core import keys
from swarmcast.core.contracts import Channel
from swarmcast.sim.neighbours import gather_agents, gather_observed, nearest_neighbours, observed_positions
from swarmcast.sim.quantize import FLOAT_BITS, check_bits, quantize

_MAX_AGE = 10_000
#: Default communication range, m. Twice the cohesion radius r_coh = 2.5 m: a neighbour that drifts
#: past r_coh stays in range while the cohesion rows pull it back. Measured on the spread start (200
#: draws): a drone's 4th-nearest drone is 2.6 m away on average and within 5 m for 97.5 % of drones;
#: in the small dataset's episodes 0.01 % of drone-steps have fewer than 4 neighbours in range
#: (docs/dmpc.md §9).
COMM_RANGE = 5.0
#: The constructor arguments that make a channel's communication graph (see :func:`regime`).
REGIME_ARGS = ("n_neighbours", "comm_range", "neighbour_rule", "lookahead")
#: How broadcasts reach receivers: on the graph's links (the paper), or everyone hears everyone.
Delivery = Literal["graph", "broadcast"]
#: Default range of a quantized plan offset, m: a plan spans P ΔT = 16 × 0.2 s = 3.2 s at most
#: v_max = 1.5 m/s, so no sample is farther than 4.8 m from where the sender was when it planned.
PLAN_LIMIT = 5.0
#: Bits of the sender's position (3 float32 numbers) that anchors a quantized plan.
ANCHOR_BITS = 3 * FLOAT_BITS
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
    """``[S, draws, N(receiver), N(sender)]`` float64 U[0,1) per directed link among real drones
    (padding gets 1.0, so ``u >= p`` never delivers to or from a padded slot for any ``p <= 1``).

    ``draws`` independent draws per link and step (e.g. one for a loss, one for a burst state):
    index ``[:, 0]`` for the first, which gives the ``[S, N, N]`` of a ``delivered`` hook. Scenario
    ``s`` draws ``draws × n_s × n_s`` numbers from ``generators[s]`` (``n_s`` = its real drones), so
    its pattern depends neither on the batch nor on the padded size ``N``.

    >>> import torch
    >>> u = link_uniforms([torch.Generator().manual_seed(0)], torch.tensor([[True, True, False]]), draws=2)
    >>> tuple(u.shape), float(u[0, 0, 2, 0])
    ((1, 2, 3, 3), 1.0)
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

    Args:
        n_neighbours, comm_range, neighbour_rule, lookahead: the communication graph (the regime).
        delivery: ``graph`` (default, the paper) delivers only on the links of the graph the
            broadcast went out on and drops a message when its link breaks; ``broadcast`` (a
            deviation) delivers every broadcast to every drone at any distance and keeps it.
        bits: ``None`` (default) sends plans as float32; an integer sends each plan as offsets from
            the sender's self-estimate, ``bits`` bits per number (:func:`swarmcast.sim.quantize.quantize`
            over ``[-plan_limit, plan_limit]``), plus that position as 3 float32 numbers.
        plan_limit: range of a quantized offset, m (:data:`PLAN_LIMIT`).

    Subclasses that read more keys (e.g. ``("scenario","seed")``) list them in ``extra_in_keys``.
    """

    extra_in_keys: ClassVar[tuple[NestedKey, ...]] = ()

    def __init__(
        self,
        n_neighbours: int = 4,
        comm_range: float = COMM_RANGE,
        neighbour_rule: Literal["nearest", "closest_approach"] = "nearest",
        lookahead: float = 1.6,
        delivery: Delivery = "graph",
        bits: int | None = None,
        plan_limit: float = PLAN_LIMIT,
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
        if delivery not in ("graph", "broadcast"):
            raise ValueError(f"delivery must be 'graph' (the paper) or 'broadcast' (every drone hears every "
                             f"broadcast), got {delivery!r}")
        if not plan_limit > 0:
            raise ValueError(f"plan_limit must be > 0 metres, got {plan_limit}")
        self.n_neighbours = n_neighbours
        self.comm_range = comm_range
        self.neighbour_rule = neighbour_rule
        self.lookahead = lookahead
        self.delivery: Delivery = delivery
        self.bits = check_bits(bits, "bits")
        self.plan_limit = float(plan_limit)
        self._buffer: torch.Tensor | None = None  # [S,N,N,P,3] latest plan i received from j
        self._age: torch.Tensor | None = None  # [S,N,N] int64 steps since that plan was sent
        self._have: torch.Tensor | None = None  # [S,N,N] bool i holds a message from j (graph delivery)
        self._links: deque[torch.Tensor] = deque()  # [S,N,N] bool graphs of the last steps, newest last
        self._anchor: torch.Tensor | None = None  # [S,N,3] each drone's self-estimate when it planned
        self._step_index = 0

    # --- bandwidth ---------------------------------------------------------------------------
    @property
    def transmissions_per_step(self) -> float:
        """Broadcasts each drone sends per control step (1.0 here; :class:`Periodic` ``1/period``)."""
        return 1.0

    @property
    def bits_per_number(self) -> int:
        """Bits of one plan number on the wire (``bits``, or 32 for float32)."""
        return FLOAT_BITS if self.bits is None else self.bits

    def message_numbers(self, horizon: int) -> int:
        """Plan numbers per message for a ``horizon``-sample plan: ``3 × horizon`` (the 3 anchor
        numbers of a quantized plan are counted in :meth:`message_bits`, not here)."""
        return 3 * int(horizon)

    def message_bits(self, horizon: int) -> int:
        """Bits of one message: the plan numbers at :attr:`bits_per_number`, plus the 3 float32
        anchor numbers when quantized (:data:`ANCHOR_BITS`)."""
        return self.message_numbers(horizon) * self.bits_per_number + (0 if self.bits is None else ANCHOR_BITS)

    def link_bits_per_second(self, horizon: int, dt: float) -> float:
        """Bits per second on one directed link: :meth:`message_bits` × broadcasts per second."""
        return float(self.message_bits(horizon) * self.transmissions_per_step / dt)

    # --- hooks ---------------------------------------------------------------------------------
    def delivered(self, td: TensorDictBase, step_index: int) -> torch.Tensor:
        """``[S, N(receiver), N(sender)]`` bool: which broadcasts arrive this step (all, here)."""
        S, N = td[keys.AGENT_MASK].shape
        return torch.ones(S, N, N, dtype=torch.bool, device=td.device)

    def sent_plans(self, td: TensorDictBase) -> torch.Tensor:
        """``[S, N(sender), P, 3]`` last step's broadcast as a receiver decodes it (quantized offsets
        re-anchored on the sender's position, or the float plan when ``bits`` is ``None``)."""
        plan = td[keys.AGENT_PREV_PLAN]
        if self.bits is None or self._anchor is None:
            return plan
        anchor = self._anchor[:, :, None, :]
        return (anchor + quantize(plan - anchor, self.bits, self.plan_limit)).to(plan.dtype)

    def outgoing(self, td: TensorDictBase, step_index: int) -> tuple[torch.Tensor, int] | None:
        """What can arrive this step: ``(plans [S, N(sender), P, 3], extra_age)`` or ``None`` (nothing).

        A plan that arrives gets age ``1 + extra_age`` and travels on the graph of ``extra_age``
        steps before last step's (the one it was sent on). Default: last step's broadcast, fresh.
        """
        return self.sent_plans(td), 0

    def reset_state(self, td: TensorDictBase) -> None:
        """Start an episode (called on reset with the reset observation); no state here."""

    @property
    def link_memory(self) -> int:
        """Largest ``extra_age`` :meth:`outgoing` returns (graphs kept for in-flight messages)."""
        return 0

    # --- the exchange --------------------------------------------------------------------------
    def _neighbours(self, td: TensorDictBase) -> torch.Tensor:
        """``[S, N, K]`` each drone's neighbours, ranked by its own observations."""
        closest = self.neighbour_rule == "closest_approach"
        return nearest_neighbours(observed_positions(td), td[keys.AGENT_MASK], self.n_neighbours,
                                  self.comm_range, vel=td[keys.AGENT_VEL] if closest else None,
                                  lookahead=self.lookahead)

    def _start(self, td: TensorDictBase, links: torch.Tensor) -> None:
        """Reset: the initial (hover) plan counts as received (from the initial neighbours only)."""
        S, N, P, _ = td[keys.AGENT_PREV_PLAN].shape
        self._step_index = 0
        self._anchor = td[keys.AGENT_POS_MEASURED].clone()
        self._buffer = self.sent_plans(td)[:, None].expand(S, N, N, P, 3).clone()
        self._age = torch.ones(S, N, N, dtype=torch.int64, device=self._buffer.device)
        self._have = links.clone() if self.delivery == "graph" else torch.ones_like(links)
        self._links = deque([links], maxlen=self.link_memory + 1)
        self.reset_state(td)

    def _advance(self, td: TensorDictBase, links: torch.Tensor) -> None:
        """One step: deliver what arrives on its links, age the rest, drop broken links' messages."""
        mask = td[keys.AGENT_MASK]
        self._step_index += 1
        aged = (self._age + 1).clamp(max=_MAX_AGE)
        # delivered() runs every step (its random streams and link states advance uniformly).
        arrive = self.delivered(td, self._step_index) & mask[:, None, :] & mask[:, :, None]
        out = self.outgoing(td, self._step_index)
        if out is None:
            self._age = aged
        else:
            plans, extra_age = out
            if self.delivery == "graph":
                history = list(self._links)
                arrive = arrive & history[max(len(history) - 1 - int(extra_age), 0)]
                self._have = self._have | arrive
            self._buffer = torch.where(arrive[..., None, None], plans[:, None], self._buffer)
            self._age = torch.where(arrive, 1 + extra_age, aged)
        if self.delivery == "graph":
            self._have = self._have & links  # a broken link loses its message
        self._links.append(links)
        self._anchor = td[keys.AGENT_POS_MEASURED].clone()

    def _exchange(self, td: TensorDictBase, reset: bool) -> TensorDictBase:
        mask = td[keys.AGENT_MASK]
        S, N = mask.shape
        ids = self._neighbours(td)
        links = _link_matrix(ids, N)
        if reset or self._buffer is None or self._buffer.shape[:2] != (S, N):
            self._start(td, links)
        else:
            self._advance(td, links)
        valid = ids >= 0
        safe = ids.clamp_min(0)
        s_idx = torch.arange(S, device=ids.device)[:, None, None]
        r_idx = torch.arange(N, device=ids.device)[None, :, None]
        received = self._buffer[s_idx, r_idx, safe]  # [S,N,K,P,3]
        age = self._age[s_idx, r_idx, safe]
        valid = valid & self._have[s_idx, r_idx, safe]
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


def _link_matrix(ids: torch.Tensor, n: int) -> torch.Tensor:
    """``[S, N(receiver), N(sender)]`` bool: ``j`` is one of ``i``'s neighbours ``ids [S, N, K]``."""
    S, N, _ = ids.shape
    links = torch.zeros(S, N, n + 1, dtype=torch.bool, device=ids.device)
    links.scatter_(2, torch.where(ids >= 0, ids, n), True)
    return links[..., :n]


def regime(channel: object) -> dict[str, object] | None:
    """``{n_neighbours, comm_range, neighbour_rule, lookahead}`` of a :class:`MessageChannel`
    (``None`` for other transforms, e.g. the sensing model)."""
    if not isinstance(channel, MessageChannel):
        return None
    return {name: getattr(channel, name) for name in REGIME_ARGS}


def recorded_regime(channel: object) -> dict[str, object] | None:
    """:func:`regime` plus the channel's ``delivery``: what a dataset manifest records of its channel
    (``delivery`` is not a regime argument: a cell may fly ``broadcast`` on a ``graph`` dataset)."""
    found = regime(channel)
    return None if found is None else {**found, "delivery": channel.delivery}  # type: ignore[attr-defined]


def gather_neighbour_states(td: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
    """Observer ``i``'s sensed positions and the velocities of its slots' neighbours:
    ``([S,N,K,3], [S,N,K,3])`` (positions from :func:`swarmcast.sim.neighbours.observed_positions`)."""
    ids = td[keys.AGENT_NEIGHBOURS]
    return gather_observed(observed_positions(td), ids), gather_agents(td[keys.AGENT_VEL], ids)
