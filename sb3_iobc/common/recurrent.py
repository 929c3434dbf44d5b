"""What IOBC adds to sb3-contrib's recurrent policies: an exact fused-LSTM training path and guide evaluation.

* ``_process_sequence``: sb3-contrib falls back to a Python loop over time whenever a training sequence contains
  an episode start. Our buffers (like sb3-contrib's) split sequences at episode starts, so a start can only be the
  FIRST step of a sequence; zeroing that sequence's initial state and running one fused LSTM call is then exact.
  Sequences with a start anywhere else (e.g. hand-made batches) still take the parent's loop.
* ``evaluate_actions_with_guide``: values, log π(a), entropy AND log π(a_guide) from ONE forward pass, so the IOBC
  term costs one extra ``log_prob`` on the same distribution, not a second LSTM pass; with ``valid=`` (the
  minibatch's mask) the encoder and the heads skip the padding that only the LSTMs need.
* ``_get_constructor_parameters`` keeps the LSTM arguments, so ``policy.save()`` / ``Policy.load()`` round-trips
  (``RecurrentActorCriticPolicy`` forgets them).
* ``encoder_weights`` / ``freeze_encoder``: start the spatial encoders from an autoencoder-pretrained file
  (``sb3-iobc pretrain-encoder``, :mod:`sb3_iobc.common.pretrain`), optionally frozen.
"""

from __future__ import annotations

import os
from typing import Any, cast

import numpy as np
import torch as th
from gymnasium import spaces
from sb3_contrib.common.recurrent.policies import (
    RecurrentActorCriticCnnPolicy,
    RecurrentActorCriticPolicy,
    RecurrentMultiInputActorCriticPolicy,
)
from sb3_contrib.common.recurrent.type_aliases import RNNStates
from stable_baselines3.common.type_aliases import Schedule
from torch import nn

from sb3_iobc.common.pretrain import EncoderWeightsError, freeze_spatial_encoders, load_encoder_weights

LSTMStates = tuple[th.Tensor, th.Tensor]


def _pair(states: tuple[th.Tensor, ...]) -> LSTMStates:
    return states[0], states[1]


def process_sequence(
    features: th.Tensor, lstm_states: LSTMStates, episode_starts: th.Tensor, lstm: nn.LSTM
) -> tuple[th.Tensor, LSTMStates]:
    """LSTM over padded sequences; one fused call when episode starts occur only at sequence starts."""
    n_seq = lstm_states[0].shape[1]
    starts = episode_starts.reshape((n_seq, -1)).swapaxes(0, 1)
    if starts.shape[0] > 1 and th.any(starts[1:] != 0.0):
        # sb3-contrib annotates the returned states as one Tensor; they are the (h, c) pair.
        return RecurrentActorCriticPolicy._process_sequence(features, lstm_states, episode_starts, lstm)  # type: ignore[return-value]
    features_sequence = features.reshape((n_seq, -1, lstm.input_size)).swapaxes(0, 1)
    keep = (1.0 - starts[0]).view(1, n_seq, 1)
    output, states = lstm(features_sequence, (keep * lstm_states[0], keep * lstm_states[1]))
    return th.flatten(output.transpose(0, 1), start_dim=0, end_dim=1), states


def select_rows(obs: Any, rows: th.Tensor | np.ndarray) -> Any:
    """The ``rows`` of an observation batch (a tensor or an array, or a dict of them)."""
    if isinstance(obs, dict):
        return {key: value[rows] for key, value in obs.items()}
    return obs[rows]


def pad_rows(values: th.Tensor, rows: th.Tensor, n: int) -> th.Tensor:
    """``values`` of ``rows`` laid out in ``n`` rows, zeros elsewhere (the inverse of ``x[rows]``; differentiable)."""
    return values.new_zeros((n, *values.shape[1:])).index_copy(0, rows, values)


class IOBCRecurrentPolicy(RecurrentActorCriticPolicy):
    """:class:`~sb3_contrib.common.recurrent.policies.RecurrentActorCriticPolicy` with the IOBC additions.

    Listed first among the bases of the CNN / multi-input variants, so its methods win and the parents' ``__init__``
    still runs (same parameters, same mathematics as sb3-contrib's policies). Two more arguments:

    :param encoder_weights: an encoder file (``sb3-iobc pretrain-encoder``) whose weights every ``SpatialEncoder``
        of the features extractor(s) that reads the file's observation key starts from (actor and critic extractors
        alike); a file made for another observation layout is refused
        (:class:`~sb3_iobc.common.pretrain.EncoderWeightsError`). A saved model holds the weights in its state
        dict, so it reloads without the file: a path that does not exist is only an error if the policy is then
        used (``predict``, ``learn``) without a state dict loaded into it.
    :param freeze_encoder: keep every ``SpatialEncoder`` fixed (``requires_grad=False``; the optimizer holds only the
        trainable parameters), e.g. the pretrained ones
    """

    # The parent's forward/predict paths call self._process_sequence (annotated there with a single-Tensor state).
    _process_sequence = staticmethod(process_sequence)  # type: ignore[assignment]

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        *args: Any,
        encoder_weights: str | os.PathLike[str] | None = None,
        freeze_encoder: bool = False,
        **kwargs: Any,
    ) -> None:
        super().__init__(observation_space, action_space, lr_schedule, *args, **kwargs)
        self.freeze_encoder = bool(freeze_encoder)
        # A path that is missing now is what reloading a saved model after the file was deleted looks like: the
        # state dict that loading brings replaces the weights anyway. Only using the policy without one is an error.
        self._missing_encoder_weights: str | None = None
        if encoder_weights is not None:
            if os.path.exists(encoder_weights):
                load_encoder_weights(self, encoder_weights)
            else:
                self._missing_encoder_weights = os.fspath(encoder_weights)
        # The parents built the optimizer over every parameter; freezing rebuilds it over the trainable ones.
        if self.freeze_encoder and not freeze_spatial_encoders(self):
            raise ValueError(
                f"freeze_encoder=True: {type(self).__name__}'s features extractor has no SpatialEncoder "
                "(use features_extractor_class=TokenObsExtractor)"
            )

    def load_state_dict(self, state_dict: Any, strict: bool = True, assign: bool = False) -> Any:
        self._missing_encoder_weights = None  # the weights come from the state dict, not the encoder file
        return super().load_state_dict(state_dict, strict=strict, assign=assign)

    def set_training_mode(self, mode: bool) -> None:
        # Called by predict() and at the start of every rollout and update: the first use of the weights.
        if self._missing_encoder_weights is not None:
            raise EncoderWeightsError(
                f"encoder weights {self._missing_encoder_weights!r}: no such file (policy_kwargs encoder_weights)"
            )
        super().set_training_mode(mode)

    def _core(
        self, obs: Any, lstm_states: RNNStates, episode_starts: th.Tensor, rows: th.Tensor | None = None
    ) -> tuple[th.Tensor, th.Tensor, LSTMStates, LSTMStates]:
        """Actor latent, critic latent and both new LSTM states: the parent's forward up to the heads.

        :param rows: the real steps of a padded training minibatch (indices into its ``episode_starts.shape[0]``
            rows); ``obs`` then holds those rows only (:func:`select_rows`). The features extractor and the MLPs run
            on them only, the LSTMs on the padded layout (zeros at the padding), and the latents returned are the
            rows'. Exact: padding only ever follows a sequence's last step, and the LSTM is causal.
        """
        features = self.extract_features(obs)
        if self.share_features_extractor:
            pi_features = vf_features = cast(th.Tensor, features)
        else:
            pi_features, vf_features = cast(tuple[th.Tensor, th.Tensor], features)
        if rows is not None:
            n = episode_starts.shape[0]
            pi_features, vf_features = pad_rows(pi_features, rows, n), pad_rows(vf_features, rows, n)
        latent_pi, states_pi = process_sequence(pi_features, _pair(lstm_states.pi), episode_starts, self.lstm_actor)
        if self.lstm_critic is not None:
            latent_vf, states_vf = process_sequence(vf_features, _pair(lstm_states.vf), episode_starts, self.lstm_critic)
        elif self.shared_lstm:
            latent_vf, states_vf = latent_pi.detach(), (states_pi[0].detach(), states_pi[1].detach())
        else:
            assert self.critic is not None
            latent_vf, states_vf = self.critic(vf_features), states_pi
        if rows is not None:
            latent_pi, latent_vf = latent_pi[rows], latent_vf[rows]
        return self.mlp_extractor.forward_actor(latent_pi), self.mlp_extractor.forward_critic(latent_vf), states_pi, states_vf

    def evaluate_actions_with_guide(
        self,
        obs: Any,
        actions: th.Tensor,
        lstm_states: RNNStates,
        episode_starts: th.Tensor,
        guide_actions: th.Tensor | None = None,
        guide_rows: th.Tensor | None = None,
        valid: th.Tensor | None = None,
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor | None, th.Tensor | None]:
        """``evaluate_actions`` plus ``log π(guide_actions | s)`` (``None`` when no guide actions are given).

        :param guide_rows: ``(N,)`` bool, the rows whose guide log-probability the caller uses (default: all)
        :param valid: ``(N,)`` bool, the real steps of a padded minibatch (the buffer's ``mask``): everything but the
            LSTMs is computed on those rows only, and the padding rows of the results hold 0. Default: every row
        """
        if valid is None:
            return self._evaluate_rows(obs, actions, lstm_states, episode_starts, guide_actions, guide_rows, None)
        rows = valid.nonzero().squeeze(1)
        compact = self._evaluate_rows(
            select_rows(obs, rows),
            actions[rows],
            lstm_states,
            episode_starts,
            None if guide_actions is None else guide_actions[rows],
            None if guide_rows is None else guide_rows[rows],
            rows,
        )
        n = valid.shape[0]
        values, log_prob, entropy, guide_log_prob = (None if x is None else pad_rows(x, rows, n) for x in compact)
        assert values is not None and log_prob is not None
        return values, log_prob, entropy, guide_log_prob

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
        """:meth:`evaluate_actions_with_guide` of the given rows (``rows``: see :meth:`_core`; None: all of them).

        ``guide_rows`` is accepted for the policies that can skip the others; a flat action distribution is cheap
        enough to evaluate everywhere.
        """
        latent_pi, latent_vf, _, _ = self._core(obs, lstm_states, episode_starts, rows)
        distribution = self._get_action_dist_from_latent(latent_pi)
        log_prob = distribution.log_prob(actions)
        guide_log_prob = distribution.log_prob(guide_actions) if guide_actions is not None else None
        return self.value_net(latent_vf), log_prob, distribution.entropy(), guide_log_prob

    def evaluate_actions(  # type: ignore[override]  # sb3-contrib's signature (it extends ActorCriticPolicy's)
        self, obs: Any, actions: th.Tensor, lstm_states: RNNStates, episode_starts: th.Tensor
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        values, log_prob, entropy, _ = self.evaluate_actions_with_guide(obs, actions, lstm_states, episode_starts)
        return values, log_prob, cast(th.Tensor, entropy)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        lstm = self.lstm_actor
        data.update(
            lstm_hidden_size=lstm.hidden_size,
            n_lstm_layers=lstm.num_layers,
            shared_lstm=self.shared_lstm,
            enable_critic_lstm=self.enable_critic_lstm,
            lstm_kwargs=self.lstm_kwargs,
            # Not encoder_weights: the weights are in the state dict, and a reload must not need the file.
            freeze_encoder=self.freeze_encoder,
        )
        return data


class MlpLstmPolicy(IOBCRecurrentPolicy):
    """sb3-contrib's ``MlpLstmPolicy`` with the IOBC additions (same parameters, same mathematics)."""


class CnnLstmPolicy(IOBCRecurrentPolicy, RecurrentActorCriticCnnPolicy):
    """sb3-contrib's ``CnnLstmPolicy`` with the IOBC additions."""


class MultiInputLstmPolicy(IOBCRecurrentPolicy, RecurrentMultiInputActorCriticPolicy):
    """sb3-contrib's ``MultiInputLstmPolicy`` with the IOBC additions."""
