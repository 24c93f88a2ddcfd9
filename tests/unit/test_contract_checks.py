"""The contract checks of ``swarmcast.testing`` catch each broken rule (and the registry builds specs
with one error type): a plugin that breaks its contract fails with the rule it broke."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDictBase
from torch import nn

from swarmcast.core import keys
from swarmcast.core.contracts import ContractError, MessagePredictor, Predictor, check_fusion_inputs
from swarmcast.core.registry import PluginError, instantiate, role_class
from swarmcast.sim.comm import MessageChannel
from swarmcast.testing import check_channel, check_message_predictor, check_predictor


class GoodCodec(MessagePredictor):
    """A minimal correct message predictor: a linear codec, std 0.1 m."""

    in_keys = [keys.SENDER_PLAN, keys.MSG_ORIGIN]

    def __init__(self, latent_dim: int = 6, message_source: str = "auto", realign: bool = True) -> None:
        super().__init__()
        self.latent_dim, self.realign = latent_dim, realign
        self.enc, self.dec = nn.Linear(48, latent_dim), nn.Linear(latent_dim, 48)
        self.set_message_source(message_source)

    def encode(self, td: TensorDictBase) -> TensorDictBase:
        td.set(keys.MSG_Z, self.enc(td[keys.SENDER_PLAN].flatten(-2)))
        return td

    def decode(self, td: TensorDictBase) -> TensorDictBase:
        from swarmcast.sim.bezier import shift_plan

        mean = td[keys.MSG_ORIGIN][..., None, :] + keys.S_P * self.dec(td[keys.MSG_Z]).unflatten(-1, (16, 3))
        age = td.get(keys.MSG_AGE, None)
        if age is not None and self.realign:
            mean = shift_plan(mean, age)
        td.set(keys.PRED_MEAN, mean)
        td.set(keys.PRED_STD, torch.full_like(mean, 0.1))
        return td


class NoEncode(GoodCodec):
    encode = MessagePredictor.encode  # the contract's default raises NotImplementedError


class NoRealign(GoodCodec):
    def __init__(self, **kwargs) -> None:
        super().__init__(realign=False, **kwargs)


class ZeroStdProbabilistic(Predictor):
    """Claims probabilistic = True but writes std 0."""

    probabilistic = True
    in_keys = [keys.FRAME_ORIGIN]

    def forward(self, td):
        mean = td[keys.FRAME_ORIGIN][..., None, :].expand(*td.batch_size, 16, 3)
        td.set(keys.PRED_MEAN, mean)
        td.set(keys.PRED_STD, torch.zeros_like(mean))
        return td


class ReadsUndeclared(Predictor):
    in_keys = [keys.FRAME_ORIGIN]

    def forward(self, td):
        mean = td[keys.TARGET_POS_HIST][..., -1:, :].expand(*td.batch_size, 16, 3)  # not declared
        td.set(keys.PRED_MEAN, mean)
        td.set(keys.PRED_STD, torch.zeros_like(mean))
        return td


class GlobalRandomLoss(MessageChannel):
    """Breaks the channel contract: draws its losses from the global torch RNG."""

    def delivered(self, td, step_index):
        S, N = td[keys.AGENT_MASK].shape
        return torch.rand(S, N, N) > 0.5


class SeededLoss(MessageChannel):
    """The same losses drawn from per-scenario streams: passes."""

    extra_in_keys = (keys.SCENARIO_SEED,)

    def reset_state(self, td):
        from swarmcast.sim.comm import channel_generator

        self._generators = [channel_generator(int(s), "seeded_loss") for s in td[keys.SCENARIO_SEED]]

    def delivered(self, td, step_index):
        from swarmcast.sim.comm import link_uniforms

        return link_uniforms(self._generators, td[keys.AGENT_MASK])[:, 0] > 0.5


def test_a_correct_codec_passes():
    check_message_predictor(GoodCodec)


def test_a_codec_without_encode_fails_naming_it():
    with pytest.raises(NotImplementedError, match="must implement encode"):
        check_message_predictor(NoEncode)


def test_a_codec_that_ignores_the_message_age_fails():
    with pytest.raises(AssertionError, match="re-align a message of age"):
        check_message_predictor(NoRealign)


def test_reading_an_undeclared_key_fails():
    with pytest.raises(KeyError):
        check_predictor(ReadsUndeclared)


def test_a_probabilistic_predictor_with_zero_std_fails():
    with pytest.raises(AssertionError, match="zero std"):
        check_predictor(ZeroStdProbabilistic)


def test_a_deterministic_prior_is_refused_by_the_fusion_contract():
    deterministic = instantiate({"class_path": "ConstantVelocity"}, "predictors")
    with pytest.raises(ContractError, match=r"deterministic.*ignore every message"):
        check_fusion_inputs(deterministic, GoodCodec())
    with pytest.raises(PluginError, match="deterministic"):
        instantiate({"class_path": "BayesFusion", "init_args": {"prior": {"class_path": "ConstantVelocity"}}},
                    "predictors")
    with pytest.raises(ContractError, match="MessagePredictor"):
        check_fusion_inputs(instantiate({"class_path": "EvolveGCN", "init_args": {"hidden": 8}}, "predictors"),
                            deterministic)


def test_a_channel_on_the_global_rng_fails_and_one_on_scenario_streams_passes():
    with pytest.raises(AssertionError, match="per-scenario streams"):
        check_channel(GlobalRandomLoss)
    check_channel(SeededLoss)


def test_instantiate_one_error_type_with_suggestions():
    with pytest.raises(PluginError, match=r"sweep\.cells\[0\]\.class_path: .*did you mean 'Lossy'"):
        instantiate({"class_path": "Lossyy"}, "channels", where="sweep.cells[0]")
    with pytest.raises(PluginError, match=r"init_args\.p_los: channel Lossy has no argument 'p_los'; did you mean"):
        instantiate({"class_path": "Lossy", "init_args": {"p_los": 0.1}}, "channels", where="x")
    with pytest.raises(PluginError, match=r"Lossy\(p_loss=2\) failed: .*\[0, 1\]"):
        instantiate({"class_path": "Lossy", "init_args": {"p_loss": 2}}, "channels", where="x")
    with pytest.raises(PluginError, match="class_path and init_args"):
        instantiate({"class_path": "Lossy", "args": {}}, "channels", where="x")
    assert isinstance(instantiate(None, "channels", role="channel"), role_class("channel"))
    built = instantiate({"class_path": "Lossy"}, "channels", defaults={"n_neighbours": 3, "unknown_default": 1})
    assert built.n_neighbours == 3  # defaults fill only arguments the constructor has
    assert instantiate(built, "channels") is built
    assert isinstance(instantiate(SeededLoss, "channels"), SeededLoss)
