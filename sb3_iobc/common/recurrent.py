"""What IOBC adds to sb3-contrib's recurrent policies: an exact fused-LSTM training path and guide evaluation.

* ``_process_sequence``: sb3-contrib falls back to a Python loop over time whenever a training sequence contains
  an episode start. Our buffers (like sb3-contrib's) split sequences at episode starts, so a start can only be the
  FIRST step of a sequence; zeroing that sequence's initial state and running one fused LSTM call is then exact.
  Sequences with a start anywhere else (e.g. hand-made batches) still take the parent's loop.
* ``evaluate_actions_with_guide``: values, log π(a), entropy AND log π(a_guide) from ONE forward pass, so the IOBC
  term costs one extra ``log_prob`` on the same distribution, not a second LSTM pass.
* ``_get_constructor_parameters`` keeps the LSTM arguments, so ``policy.save()`` / ``Policy.load()`` round-trips
  (``RecurrentActorCriticPolicy`` forgets them).
"""

from __future__ import annotations

from typing import Any

import torch as th
from sb3_contrib.common.recurrent.policies import (
    RecurrentActorCriticCnnPolicy,
    RecurrentActorCriticPolicy,
    RecurrentMultiInputActorCriticPolicy,
)
from sb3_contrib.common.recurrent.type_aliases import RNNStates
from torch import nn


def process_sequence(
    features: th.Tensor, lstm_states: tuple[th.Tensor, th.Tensor], episode_starts: th.Tensor, lstm: nn.LSTM
) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
    """LSTM over padded sequences; one fused call when episode starts occur only at sequence starts."""
    n_seq = lstm_states[0].shape[1]
    starts = episode_starts.reshape((n_seq, -1)).swapaxes(0, 1)
    if starts.shape[0] > 1 and th.any(starts[1:] != 0.0):
        return RecurrentActorCriticPolicy._process_sequence(features, lstm_states, episode_starts, lstm)
    features_sequence = features.reshape((n_seq, -1, lstm.input_size)).swapaxes(0, 1)
    keep = (1.0 - starts[0]).view(1, n_seq, 1)
    output, states = lstm(features_sequence, (keep * lstm_states[0], keep * lstm_states[1]))
    return th.flatten(output.transpose(0, 1), start_dim=0, end_dim=1), states


class IOBCPolicyMixin:
    """Mixed into a :class:`~sb3_contrib.common.recurrent.policies.RecurrentActorCriticPolicy` subclass."""

    _process_sequence = staticmethod(process_sequence)

    def _latents(self, obs: Any, lstm_states: RNNStates, episode_starts: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Actor and critic latents for a batch of (padded) sequences; the parent's ``evaluate_actions`` up to the heads."""
        features = self.extract_features(obs)  # type: ignore[attr-defined]
        if self.share_features_extractor:  # type: ignore[attr-defined]
            pi_features = vf_features = features
        else:
            pi_features, vf_features = features
        latent_pi, _ = self._process_sequence(pi_features, lstm_states.pi, episode_starts, self.lstm_actor)  # type: ignore[attr-defined]
        if self.lstm_critic is not None:  # type: ignore[attr-defined]
            latent_vf, _ = self._process_sequence(vf_features, lstm_states.vf, episode_starts, self.lstm_critic)  # type: ignore[attr-defined]
        elif self.shared_lstm:  # type: ignore[attr-defined]
            latent_vf = latent_pi.detach()
        else:
            latent_vf = self.critic(vf_features)  # type: ignore[attr-defined]
        latent_pi = self.mlp_extractor.forward_actor(latent_pi)  # type: ignore[attr-defined]
        latent_vf = self.mlp_extractor.forward_critic(latent_vf)  # type: ignore[attr-defined]
        return latent_pi, latent_vf

    def evaluate_actions_with_guide(
        self,
        obs: Any,
        actions: th.Tensor,
        lstm_states: RNNStates,
        episode_starts: th.Tensor,
        guide_actions: th.Tensor | None = None,
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor | None, th.Tensor | None]:
        """``evaluate_actions`` plus ``log π(guide_actions | s)`` (``None`` when no guide actions are given)."""
        latent_pi, latent_vf = self._latents(obs, lstm_states, episode_starts)
        distribution = self._get_action_dist_from_latent(latent_pi)  # type: ignore[attr-defined]
        log_prob = distribution.log_prob(actions)
        guide_log_prob = distribution.log_prob(guide_actions) if guide_actions is not None else None
        return self.value_net(latent_vf), log_prob, distribution.entropy(), guide_log_prob  # type: ignore[attr-defined]

    def evaluate_actions(
        self, obs: Any, actions: th.Tensor, lstm_states: RNNStates, episode_starts: th.Tensor
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor | None]:
        values, log_prob, entropy, _ = self.evaluate_actions_with_guide(obs, actions, lstm_states, episode_starts)
        return values, log_prob, entropy

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()  # type: ignore[misc]
        lstm = self.lstm_actor  # type: ignore[attr-defined]
        data.update(
            lstm_hidden_size=lstm.hidden_size,
            n_lstm_layers=lstm.num_layers,
            shared_lstm=self.shared_lstm,  # type: ignore[attr-defined]
            enable_critic_lstm=self.enable_critic_lstm,  # type: ignore[attr-defined]
            lstm_kwargs=self.lstm_kwargs,  # type: ignore[attr-defined]
        )
        return data


class MlpLstmPolicy(IOBCPolicyMixin, RecurrentActorCriticPolicy):
    """sb3-contrib's ``MlpLstmPolicy`` with the IOBC additions (same parameters, same mathematics)."""


class CnnLstmPolicy(IOBCPolicyMixin, RecurrentActorCriticCnnPolicy):
    """sb3-contrib's ``CnnLstmPolicy`` with the IOBC additions."""


class MultiInputLstmPolicy(IOBCPolicyMixin, RecurrentMultiInputActorCriticPolicy):
    """sb3-contrib's ``MultiInputLstmPolicy`` with the IOBC additions."""
