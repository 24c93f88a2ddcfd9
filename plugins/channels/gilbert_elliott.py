"""``GilbertElliott`` channel: bursty loss from a two-state (Good/Bad) Markov chain per directed link.

Reads/writes: see :class:`swarmcast.sim.comm.MessageChannel`, plus the scenario seed::

    reads   ("agents","pos_measured"|"vel") [S,N,3], ("agents","mask") [S,N], ("agents","prev_plan") [S,N,P,3],
            ("scenario","seed") [S] int64
    writes  ("agents","neighbours") [S,N,K], ("message","received") [S,N,K,P,3],
            ("message","age") [S,N,K] int64, ("message","valid") [S,N,K] bool

Each link sender j -> receiver i has a state kept across steps. At reset it is drawn from the
stationary distribution; at every step k >= 1 it first moves (Good -> Bad with ``p_good_to_bad``,
Bad -> Good with ``p_bad_to_good``), then the message is lost with ``loss_good`` or ``loss_bad``
according to the new state. Stationary rates::

    π_bad = p_good_to_bad / (p_good_to_bad + p_bad_to_good)
    loss  = (1 - π_bad) · loss_good + π_bad · loss_bad

and a Bad spell lasts ``1 / p_bad_to_good`` steps on average (with ``loss_bad = 1`` that is the
mean burst of consecutive losses). Draws come from the scenario's own ``"gilbert_elliott"``
stream (:func:`swarmcast.sim.comm.channel_generator`), so they depend only on its seed.

Example:
    >>> from swarmcast_plugins.channels.gilbert_elliott import GilbertElliott
    >>> round(GilbertElliott(p_good_to_bad=0.05, p_bad_to_good=0.5).stationary_loss, 4)
    0.0909
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch
from tensordict import TensorDictBase

from swarmcast.core import keys
from swarmcast.sim.comm import MessageChannel, channel_generator, link_uniforms


class GilbertElliott(MessageChannel):
    """Two-state Markov (Gilbert-Elliott) burst loss per directed link, state reset at env reset."""

    extra_in_keys = (keys.SCENARIO_SEED,)
    stream: ClassVar[str] = "gilbert_elliott"

    def __init__(
        self,
        p_good_to_bad: float = 0.05,
        p_bad_to_good: float = 0.5,
        loss_good: float = 0.0,
        loss_bad: float = 1.0,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        for name, value in (("p_good_to_bad", p_good_to_bad), ("p_bad_to_good", p_bad_to_good),
                            ("loss_good", loss_good), ("loss_bad", loss_bad)):
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"GilbertElliott.{name} must be a probability in [0, 1], got {value}")
        if p_good_to_bad + p_bad_to_good == 0:
            raise ValueError("GilbertElliott.p_good_to_bad + p_bad_to_good must be > 0 (else the state never "
                             "changes and has no stationary distribution)")
        self.p_good_to_bad = float(p_good_to_bad)
        self.p_bad_to_good = float(p_bad_to_good)
        self.loss_good = float(loss_good)
        self.loss_bad = float(loss_bad)
        self._generators: list[torch.Generator] = []
        self._bad: torch.Tensor | None = None  # [S,N,N] bool link state

    @property
    def stationary_bad(self) -> float:
        """Long-run fraction of steps a link spends in the Bad state."""
        return self.p_good_to_bad / (self.p_good_to_bad + self.p_bad_to_good)

    @property
    def stationary_loss(self) -> float:
        """Long-run loss rate ``(1 - π_bad) loss_good + π_bad loss_bad``."""
        pi = self.stationary_bad
        return (1.0 - pi) * self.loss_good + pi * self.loss_bad

    def reset_state(self, td: TensorDictBase) -> None:
        """Per-scenario generators; link states drawn from the stationary distribution."""
        self._generators = [channel_generator(int(s), self.stream) for s in td[keys.SCENARIO_SEED]]
        mask = td[keys.AGENT_MASK]
        self._bad = link_uniforms(self._generators, mask)[:, 0] < self.stationary_bad

    def delivered(self, td: TensorDictBase, step_index: int) -> torch.Tensor:
        """``[S, N, N]`` bool: move every link's state one step, then draw its loss."""
        mask = td[keys.AGENT_MASK]
        if self._bad is None or self._bad.shape != (*mask.shape, mask.shape[-1]):
            self.reset_state(td)
        u = link_uniforms(self._generators, mask, draws=2)
        move, lose = u[:, 0], u[:, 1]
        self._bad = torch.where(self._bad, move >= self.p_bad_to_good, move < self.p_good_to_bad)
        loss = torch.where(self._bad, self.loss_bad, self.loss_good)
        return lose >= loss
