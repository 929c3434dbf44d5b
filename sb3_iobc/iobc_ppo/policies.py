"""Policies of IOBCRecurrentPPO: the stock recurrent ones with IOBC additions, and the autoregressive token policy."""

from __future__ import annotations

from typing import Any

import torch as th
from gymnasium import spaces
from sb3_contrib.common.recurrent.type_aliases import RNNStates
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import Schedule
from torch import nn

from sb3_iobc.common.extractors import TokenObsExtractor
from sb3_iobc.common.recurrent import CnnLstmPolicy, IOBCRecurrentPolicy, MlpLstmPolicy, MultiInputLstmPolicy, process_sequence
from sb3_iobc.common.tokens import GrammarSpec, TokenDecoder, TokenSentenceDistribution


class AutoregressiveLstmPolicy(IOBCRecurrentPolicy):
    """Spatial encoder + vector MLP → LSTM core → autoregressive masked token decoder (paper §3.2-3.3, Fig. 3-4).

    The action is a ``MultiDiscrete`` sentence. With a ``token_grammar`` on the action space (see
    :mod:`sb3_iobc.common.tokens`) each token is drawn under the grammar automaton AND the observation's
    ``token_mask`` row for the automaton state; without one, each position is a categorical over ``nvec[i]``
    values, optionally masked by a flat ``obs["action_mask"]``. Works in ``IOBCRecurrentPPO`` and in plain
    ``RecurrentPPO``.

    Arguments are those of :class:`~sb3_contrib.common.recurrent.policies.RecurrentActorCriticPolicy`, with other
    defaults (``TokenObsExtractor``, ``lstm_hidden_size=128``, ``net_arch=[128]``, ReLU), plus:

    :param decoder_embed_dim: token embedding size of the decoder
    :param decoder_hidden_dim: GRU hidden size of the decoder
    :param mask_key: observation key of the token mask (default: the grammar's ``mask_key``, else ``"action_mask"``)
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = TokenObsExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        lstm_hidden_size: int = 128,
        decoder_embed_dim: int = 32,
        decoder_hidden_dim: int = 128,
        mask_key: str | None = None,
        **kwargs: Any,
    ) -> None:
        self.grammar_spec = GrammarSpec.from_action_space(action_space, mask_key)
        self.decoder_embed_dim = decoder_embed_dim
        self.decoder_hidden_dim = decoder_hidden_dim
        self.mask_key = mask_key
        if features_extractor_class is TokenObsExtractor and not isinstance(observation_space, spaces.Dict):
            from stable_baselines3.common.torch_layers import FlattenExtractor

            features_extractor_class = FlattenExtractor
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=[128] if net_arch is None else net_arch,
            activation_fn=activation_fn,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=features_extractor_kwargs,
            lstm_hidden_size=lstm_hidden_size,
            **kwargs,
        )

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        # Replace the flat multi-categorical head with the decoder (the optimizer is rebuilt by the parent after this).
        self.action_net = TokenDecoder(
            self.mlp_extractor.latent_dim_pi, self.grammar_spec, self.decoder_embed_dim, self.decoder_hidden_dim
        )

    @property
    def decoder(self) -> TokenDecoder:
        assert isinstance(self.action_net, TokenDecoder)
        return self.action_net

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            decoder_embed_dim=self.decoder_embed_dim, decoder_hidden_dim=self.decoder_hidden_dim, mask_key=self.mask_key
        )
        return data

    # ------------------------------------------------------------------ acting
    def forward(  # type: ignore[override]  # sb3-contrib's recurrent signature
        self, obs: Any, lstm_states: RNNStates, episode_starts: th.Tensor, deterministic: bool = False
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor, RNNStates]:
        latent_pi, latent_vf, states_pi, states_vf = self._core(obs, lstm_states, episode_starts)
        actions, log_prob, _ = self.decoder.sample(latent_pi, self.decoder.observation_mask(obs), deterministic)
        return actions, self.value_net(latent_vf), log_prob, RNNStates(states_pi, states_vf)

    def get_distribution(  # type: ignore[override]
        self, obs: Any, lstm_states: tuple[th.Tensor, th.Tensor], episode_starts: th.Tensor
    ) -> tuple[TokenSentenceDistribution, tuple[th.Tensor, ...]]:
        features = super(ActorCriticPolicy, self).extract_features(obs, self.pi_features_extractor)
        latent_pi, states = process_sequence(features, lstm_states, episode_starts, self.lstm_actor)
        latent_pi = self.mlp_extractor.forward_actor(latent_pi)
        return TokenSentenceDistribution(self.decoder, latent_pi, self.decoder.observation_mask(obs)), states

    def evaluate_actions_with_guide(
        self,
        obs: Any,
        actions: th.Tensor,
        lstm_states: RNNStates,
        episode_starts: th.Tensor,
        guide_actions: th.Tensor | None = None,
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor | None, th.Tensor | None]:
        latent_pi, latent_vf, _, _ = self._core(obs, lstm_states, episode_starts)
        mask = self.decoder.observation_mask(obs)
        log_prob, entropy = self.decoder.evaluate(latent_pi, mask, actions)
        guide_log_prob = None if guide_actions is None else self.decoder.evaluate(latent_pi, mask, guide_actions)[0]
        return self.value_net(latent_vf), log_prob, entropy, guide_log_prob


__all__ = ["AutoregressiveLstmPolicy", "CnnLstmPolicy", "MlpLstmPolicy", "MultiInputLstmPolicy"]
