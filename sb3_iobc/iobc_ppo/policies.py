"""Policies of IOBCRecurrentPPO: the stock recurrent ones with IOBC additions, and the autoregressive token policy."""

from __future__ import annotations

from functools import partial
from typing import Any

import numpy as np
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
    :param spatial_head: read coordinate tokens off the image with the decoder's spatial head (used when the
        grammar names ``coordinate_axes`` and the observation has its ``spatial_key`` image; see
        :mod:`sb3_iobc.common.tokens`)
    :param spatial_dim: channels of the spatial head's full-resolution features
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
        spatial_head: bool = True,
        spatial_dim: int = 16,
        **kwargs: Any,
    ) -> None:
        self.grammar_spec = GrammarSpec.from_action_space(action_space, mask_key)
        self.decoder_embed_dim = decoder_embed_dim
        self.decoder_hidden_dim = decoder_hidden_dim
        self.mask_key = mask_key
        self.spatial_head = spatial_head
        self.spatial_dim = spatial_dim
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
        image = self._spatial_image_space()
        self.action_net = TokenDecoder(
            self.mlp_extractor.latent_dim_pi,
            self.grammar_spec,
            self.decoder_embed_dim,
            self.decoder_hidden_dim,
            spatial_in_channels=None if image is None else int(image.shape[0]),
            map_size=0 if image is None else int(image.shape[-1]),
            spatial_dim=self.spatial_dim,
            spatial_scale=1.0 / 255.0 if image is not None and image.dtype == np.uint8 else 1.0,
        )

    def _spatial_image_space(self) -> spaces.Box | None:
        """The ``(C, N, N)`` image the grammar's coordinate tokens index, if the spatial head applies."""
        key = self.grammar_spec.spatial_key
        if not self.spatial_head or self.grammar_spec.coordinate_axes is None or key is None:
            return None
        if not isinstance(self.observation_space, spaces.Dict) or key not in self.observation_space.spaces:
            return None
        image = self.observation_space.spaces[key]
        if not isinstance(image, spaces.Box) or len(image.shape) != 3 or image.shape[1] != image.shape[2]:
            raise ValueError(f"spatial head: obs[{key!r}] must be a (C, N, N) Box, got {image}")
        return image

    @property
    def decoder(self) -> TokenDecoder:
        assert isinstance(self.action_net, TokenDecoder)
        return self.action_net

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            decoder_embed_dim=self.decoder_embed_dim,
            decoder_hidden_dim=self.decoder_hidden_dim,
            mask_key=self.mask_key,
            spatial_head=self.spatial_head,
            spatial_dim=self.spatial_dim,
        )
        return data

    # ------------------------------------------------------------------ acting
    def forward(  # type: ignore[override]  # sb3-contrib's recurrent signature
        self, obs: Any, lstm_states: RNNStates, episode_starts: th.Tensor, deterministic: bool = False
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor, RNNStates]:
        latent_pi, latent_vf, states_pi, states_vf = self._core(obs, lstm_states, episode_starts)
        decoder = self.decoder
        actions, log_prob, _ = decoder.sample(
            latent_pi, decoder.observation_mask(obs), deterministic, partial(decoder.spatial_features, obs), False
        )
        return actions, self.value_net(latent_vf), log_prob, RNNStates(states_pi, states_vf)

    def get_distribution(  # type: ignore[override]
        self, obs: Any, lstm_states: tuple[th.Tensor, th.Tensor], episode_starts: th.Tensor
    ) -> tuple[TokenSentenceDistribution, tuple[th.Tensor, ...]]:
        features = super(ActorCriticPolicy, self).extract_features(obs, self.pi_features_extractor)
        latent_pi, states = process_sequence(features, lstm_states, episode_starts, self.lstm_actor)
        latent_pi = self.mlp_extractor.forward_actor(latent_pi)
        decoder = self.decoder
        dist = TokenSentenceDistribution(decoder, latent_pi, decoder.observation_mask(obs), obs)
        return dist, states

    def _evaluate_rows(
        self,
        obs: Any,
        actions: th.Tensor,
        lstm_states: RNNStates,
        episode_starts: th.Tensor,
        guide_actions: th.Tensor | None,
        guide_rows: th.Tensor | None,
        rows: th.Tensor | None,
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor | None, th.Tensor | None]:
        """Values, log π(a), entropy and log π(a_guide) from one pass of the encoder, the LSTM core and the decoder.

        ``guide_rows``: ``(B,)`` bool, the rows whose guide log-probability the caller uses (default: all). The
        guide's sentence is decoded only on those rows, and only where it differs from the agent's (an identical
        sentence has the agent's log-probability, gradient included), stacked with the agent's sentences in the
        same teacher-forced pass. Rows outside ``guide_rows`` hold 0. ``rows``: see :meth:`_core` (the padding of a
        training minibatch is never decoded).
        """
        latent_pi, latent_vf, _, _ = self._core(obs, lstm_states, episode_starts, rows)
        decoder = self.decoder
        mask = decoder.observation_mask(obs)
        walked = decoder.walk(actions)
        needs_image = decoder.coordinate_rows(walked[0])  # the spatial head's convolutions only where a cell is named
        shared = None  # the guide's rows whose sentence equals the agent's
        differing = None  # those whose sentence differs: their index, sentences and walk
        if guide_actions is not None:
            guide_actions = guide_actions.to(actions.dtype)
            wanted = th.ones_like(needs_image) if guide_rows is None else guide_rows.bool()
            same = (guide_actions == actions).all(dim=1)
            shared = wanted & same
            index = (wanted & ~same).nonzero().squeeze(1)
            if index.numel():
                sentences = guide_actions[index]
                guide_walked = decoder.walk(sentences)
                needs_image = needs_image.index_put((index,), needs_image[index] | decoder.coordinate_rows(guide_walked[0]))
                differing = (index, sentences, guide_walked)
        # Features of the rows that need them only, read through an index (no zero-filled full-batch tensor).
        compact = decoder.compact_spatial_features(obs, needs_image)
        spatial, spatial_index = (None, None) if compact is None else compact
        if shared is None or differing is None:
            log_prob, entropy = decoder.evaluate(latent_pi, mask, actions, spatial, walked, spatial_index)
            guide_log_prob = None if shared is None else th.where(shared, log_prob, th.zeros_like(log_prob))
            return self.value_net(latent_vf), log_prob, entropy, guide_log_prob
        # One teacher-forced pass over the agent's sentences AND the differing guide sentences, stacked: one GRU call,
        # one head, one softmax (the guide rows' entropies are computed and left unread). Their spatial features are
        # read in place through the index: no copy of the guided rows' feature maps.
        index, sentences, (guide_states, guide_columns) = differing
        n = actions.shape[0]

        def and_again(agent: th.Tensor) -> th.Tensor:  # the agent's rows, then those of the differing guide rows
            return th.cat([agent, agent[index]])

        log_prob_both, entropy_both = decoder.evaluate(
            and_again(latent_pi),
            None if mask is None else and_again(mask),
            th.cat([actions, sentences]),
            spatial,
            (th.cat([walked[0], guide_states]), th.cat([walked[1], guide_columns])),
            None if spatial_index is None else and_again(spatial_index),
        )
        log_prob, entropy = log_prob_both[:n], entropy_both[:n]
        guide_log_prob = th.where(shared, log_prob, th.zeros_like(log_prob)).index_put((index,), log_prob_both[n:])
        return self.value_net(latent_vf), log_prob, entropy, guide_log_prob


__all__ = ["AutoregressiveLstmPolicy", "CnnLstmPolicy", "MlpLstmPolicy", "MultiInputLstmPolicy"]
