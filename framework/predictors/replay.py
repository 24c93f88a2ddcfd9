"""Replay a predictor over stored episodes, step by step, the way the closed loop runs it: its own
previous predictions become the ``("prev_pred", ·)`` inputs of training (docs/predictors.md §2.3, §3).

A sensing predictor's query module (the paper's EG) reads ``Ũ_j^{k−1}``, the drone's *previous
prediction* of ``j``. Trained
on ``j``'s true previous plan, it meets its own (worse) predictions in the closed loop. Replaying
the predictor over the dataset's episodes with :class:`~swarmcast.predictors.closed_loop_predictor.ClosedLoopPredictor`
— the same wrapper, the same window, the same shift rule and cold start, messages as the dataset's
ideal channel delivered them (the neighbours' plans of step ``k − 1``, age 1) — gives, for every
(step, ego, neighbour slot), exactly the input the closed loop would feed on those states. Exact
under common-mode sensing; a dataset stores each drone's own sensed position only, so with the default
per-observer noise the closed loop's inputs differ from the replay's by the observers' own noise
(σ = 4 mm on the presets)::

    reads   the dataset keys of swarmcast.data.features.EPISODE_KEYS, ("agents","pos") [S,T+1,N,3]
    returns ("replay","prev_mean") [S,T,N,K,P,3] m world, ("replay","prev_valid") [S,T,N,K] bool

Example:
    >>> from swarmcast.predictors.replay import replay_previous_predictions
    >>> callable(replay_previous_predictions)
    True
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase

from swarmcast.core import keys
from swarmcast.core.contracts import Predictor
from swarmcast.data.features import REPLAY_PREV_MEAN, REPLAY_PREV_VALID, FeatureConfig
from swarmcast.predictors.closed_loop_predictor import PRED_PREV_INPUT, PRED_PREV_VALID, ClosedLoopPredictor

#: Episode keys the replay reads.
REPLAY_EPISODE_KEYS = (keys.AGENT_MASK, keys.AGENT_POS_MEASURED, keys.AGENT_PLAN, keys.AGENT_NEIGHBOURS,
                       keys.AGENT_POS, keys.OBSTACLE_CENTER, keys.OBSTACLE_AXES, keys.SCENARIO_GOAL)


def step_observation(episodes: TensorDictBase, k: int) -> TensorDict:
    """The env observation of step ``k`` as the ideal channel delivered it (batch ``[S]``)."""
    nbr = episodes.get(keys.AGENT_NEIGHBOURS)[:, k]  # [S,N,K]
    S, N, _ = nbr.shape
    plans = episodes.get(keys.AGENT_PLAN)
    if k == 0:  # everyone starts hovering at its start position, and knows it
        start = episodes.get(keys.AGENT_POS)[:, 0]
        sent = start[:, :, None, :].expand(S, N, plans.shape[-2], 3)
    else:
        sent = plans[:, k - 1]
    valid = nbr >= 0
    received = sent[torch.arange(S)[:, None, None], nbr.clamp_min(0)]  # [S,N,K,P,3]
    return TensorDict({
        keys.AGENT_POS_MEASURED: episodes.get(keys.AGENT_POS_MEASURED)[:, k],
        keys.AGENT_MASK: episodes.get(keys.AGENT_MASK),
        keys.AGENT_NEIGHBOURS: nbr,
        keys.AGENT_PREV_PLAN: sent.to(torch.float32),  # each drone's broadcast of the end of step k - 1
        keys.MSG_RECEIVED: torch.where(valid[..., None, None], received, 0.0).to(torch.float32),
        keys.MSG_AGE: valid.to(torch.int64),
        keys.MSG_VALID: valid,
        keys.OBSTACLE_CENTER: episodes.get(keys.OBSTACLE_CENTER),
        keys.OBSTACLE_AXES: episodes.get(keys.OBSTACLE_AXES),
        keys.SCENARIO_GOAL: episodes.get(keys.SCENARIO_GOAL),
        keys.STEP_COUNT: torch.full((S, 1), k, dtype=torch.int64),
    }, batch_size=[S])


@torch.no_grad()
def replay_previous_predictions(predictor: Predictor, episodes: TensorDictBase, features: FeatureConfig,
                                fresh_age: int = 1, max_message_age: int = 8,
                                scenarios_per_batch: int = 32) -> TensorDict:
    """``("replay","prev_mean"|"prev_valid")`` of ``episodes [S]`` (see the module docstring).

    ``predictor`` runs in eval mode and decodes received messages, as the closed loop runs it; both are
    restored afterwards (the replay runs in the middle of training)."""
    wrapper = ClosedLoopPredictor(predictor, features, fresh_age=fresh_age, max_message_age=max_message_age)
    nbr = episodes.get(keys.AGENT_NEIGHBOURS)
    S, T, N, K = nbr.shape
    P = episodes.get(keys.AGENT_PLAN).shape[-2]
    mean = torch.zeros(S, T, N, K, P, 3)
    valid = torch.zeros(S, T, N, K, dtype=torch.bool)
    was_training = predictor.training
    source = getattr(predictor, "message_source", None)
    predictor.eval()
    if source is not None and source != "received":
        predictor.set_message_source("received")  # the closed loop decodes what the channel delivered
    try:
        for start in range(0, S, scenarios_per_batch):
            part = episodes[start:start + scenarios_per_batch]
            wrapper.reset()
            for k in range(T):
                out = wrapper(step_observation(part, k))
                mean[start:start + part.batch_size[0], k] = out.get(PRED_PREV_INPUT).to(mean.dtype)
                valid[start:start + part.batch_size[0], k] = out.get(PRED_PREV_VALID)
    finally:
        predictor.train(was_training)
        if source is not None and source != "received":
            predictor.set_message_source(source)
    return TensorDict({REPLAY_PREV_MEAN: mean, REPLAY_PREV_VALID: valid}, batch_size=[S])
