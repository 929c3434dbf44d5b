"""Autoregressive, masked generation of a token sentence (a ``MultiDiscrete`` action), paper §3.3 and Figure 4.

Grammar protocol (duck typing; nothing here imports an env package). If the action space has a
``token_grammar`` attribute, it is read as an automaton with:

* ``num_states`` S, ``initial_state``;
* ``transitions``: ``(S, V)`` int array, the state after each token;
* ``allowed``: ``(S, V)`` bool array, the tokens the grammar allows in each state (never all False);
* ``mask_rows``: ``(S,)`` int array, the row of the observation's mask that further restricts each state (-1: none);
* ``mask_key``: the observation key of that ``(K, V)`` mask;
* optionally ``coordinate_axes``: ``(S,)`` int array, 0 where a state's token is a map column ``x``, 1 where it is a
  map row ``y``, -1 elsewhere, and ``spatial_key``: the observation key of a ``(C, N, N)`` image indexed
  ``[channel, y, x]`` whose cells those tokens ``0 … N-1`` name. With them the decoder can add **spatial logits**
  for coordinate tokens, read from full-resolution convolution features of the image (the pointer-style spatial
  action heads of fully-convolutional agents): a score map ``s(y, x)`` from the decoder's state gives the ``x``
  token ``logsumexp_y s(y, x)`` and the ``y`` token ``s(y, x_chosen)``, in the column of the ``x`` just named.

Without ``token_grammar`` a plain ``MultiDiscrete(nvec)`` becomes a trivial automaton whose state is the position;
an optional flat mask ``obs["action_mask"]`` of length ``sum(nvec)`` (MaskablePPO's layout) restricts each position.

Probabilities: ``log π(a|s) = Σ_i log π(a_i | s, a_<i)`` where each factor is a softmax over the tokens that the
automaton state after ``a_<i`` AND the observation's mask allow (masked logits are set to a large finite negative,
never ``-inf``, so no NaN can appear). The entropy reported is the sum of the per-position conditional entropies
along the given sentence, ``Σ_i H(π(· | s, a_<i))``: by the chain rule its expectation over sentences is the
sentence entropy, which is what PPO's entropy bonus needs. Positions where exactly one token is allowed (e.g. the
padding after a finished sentence) contribute exactly 0 to both.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from torch import nn

MASKED_LOGIT = -1e9  # finite: an all-masked row (impossible by construction) would still give a uniform, not NaN
IMPOSSIBLE_LOG_PROB = -1e6  # a sentence below this log-probability contains a token the masks forbid


@dataclass
class GrammarSpec:
    """A grammar automaton as numpy tables (see the module docstring for the protocol)."""

    transitions: np.ndarray
    allowed: np.ndarray
    mask_rows: np.ndarray
    initial_state: int
    mask_key: str | None
    length: int
    vocab_size: int
    flat_mask_index: np.ndarray | None = None  # (L, V) index into a flat MultiDiscrete mask, -1 where none
    coordinate_axes: np.ndarray | None = None  # (S,) 0: map column x, 1: map row y, -1: not a coordinate
    spatial_key: str | None = None

    @classmethod
    def from_action_space(cls, space: spaces.Space, mask_key: str | None = None) -> GrammarSpec:
        if not isinstance(space, spaces.MultiDiscrete) or len(space.nvec.shape) != 1:
            raise TypeError(f"the autoregressive token policy needs a 1-D MultiDiscrete action space, got {space}")
        length = int(space.nvec.shape[0])
        grammar = getattr(space, "token_grammar", None)
        if grammar is not None:
            transitions = np.asarray(grammar.transitions, dtype=np.int64)
            allowed = np.asarray(grammar.allowed, dtype=bool)
            rows = np.asarray(grammar.mask_rows, dtype=np.int64)
            if transitions.shape != allowed.shape or transitions.shape[0] != rows.shape[0]:
                raise ValueError("token_grammar: transitions, allowed and mask_rows disagree on the number of states")
            if transitions.shape[1] != int(space.nvec.max()):
                raise ValueError(f"token_grammar has {transitions.shape[1]} tokens, the action space {int(space.nvec.max())}")
            if not allowed.any(axis=1).all():
                raise ValueError("token_grammar: some state allows no token at all")
            key = mask_key if mask_key is not None else getattr(grammar, "mask_key", None)
            axes = getattr(grammar, "coordinate_axes", None)
            if axes is not None:
                axes = np.asarray(axes, dtype=np.int64)
                if axes.shape != rows.shape or not np.isin(axes, (-1, 0, 1)).all():
                    raise ValueError("token_grammar.coordinate_axes must be (S,) with values -1, 0 or 1")
            return cls(transitions, allowed, rows, int(grammar.initial_state), key, length, transitions.shape[1],
                       coordinate_axes=axes, spatial_key=getattr(grammar, "spatial_key", None))  # fmt: skip
        vocab = int(space.nvec.max())
        states = length + 1
        transitions = np.minimum(np.arange(states) + 1, length)[:, None].repeat(vocab, axis=1)
        allowed = np.zeros((states, vocab), dtype=bool)
        for i, n in enumerate(space.nvec):
            allowed[i, : int(n)] = True
        allowed[length, 0] = True
        offsets = np.concatenate([[0], np.cumsum(space.nvec)[:-1]])
        flat = np.where(allowed[:length], offsets[:, None] + np.arange(vocab)[None, :], -1)
        rows = np.append(np.arange(length), -1)
        return cls(transitions, allowed, rows, 0, mask_key or "action_mask", length, vocab, flat_mask_index=flat)


class TokenDecoder(nn.Module):
    """A GRU over the sentence, fed the previous token, initialized from the policy latent.

    :param latent_dim: size of the actor latent (after the LSTM core and the actor MLP)
    :param grammar: the automaton
    :param embed_dim: token embedding size
    :param hidden_dim: GRU hidden size
    :param spatial_in_channels: channels of ``obs[grammar.spatial_key]``; with ``grammar.coordinate_axes`` this adds
        the spatial coordinate head (module docstring). None: no spatial head
    :param map_size: N, the image's side (tokens ``0 … N-1`` are its cells)
    :param spatial_dim: channels of the spatial head's full-resolution features
    :param spatial_scale: factor applied to the image (1/255 for uint8 images)
    """

    transitions: th.Tensor
    allowed: th.Tensor
    mask_rows: th.Tensor
    flat_mask_index: th.Tensor | None
    axes: th.Tensor | None

    def __init__(
        self,
        latent_dim: int,
        grammar: GrammarSpec,
        embed_dim: int = 32,
        hidden_dim: int = 128,
        spatial_in_channels: int | None = None,
        map_size: int = 0,
        spatial_dim: int = 16,
        spatial_scale: float = 1.0,
    ) -> None:
        super().__init__()
        self.length = grammar.length
        self.vocab_size = grammar.vocab_size
        self.initial_state = grammar.initial_state
        self.mask_key = grammar.mask_key
        self.register_buffer("transitions", th.as_tensor(grammar.transitions, dtype=th.long), persistent=False)
        self.register_buffer("allowed", th.as_tensor(grammar.allowed, dtype=th.bool), persistent=False)
        self.register_buffer("mask_rows", th.as_tensor(grammar.mask_rows, dtype=th.long), persistent=False)
        flat = grammar.flat_mask_index
        self.register_buffer("flat_mask_index", None if flat is None else th.as_tensor(flat, dtype=th.long), persistent=False)
        self.init = nn.Linear(latent_dim, hidden_dim)
        self.embed = nn.Embedding(self.vocab_size + 1, embed_dim)  # the last index is "begin of sentence"
        self.gru = nn.GRU(embed_dim, hidden_dim, batch_first=True)
        self.head = nn.Linear(hidden_dim, self.vocab_size)
        nn.init.orthogonal_(self.head.weight, gain=0.01)  # near-uniform initial policy, as SB3 does for action nets
        nn.init.zeros_(self.head.bias)
        self.spatial_key = grammar.spatial_key
        self.map_size = map_size
        self.spatial_scale = spatial_scale
        self.spatial: nn.Module | None = None
        self.query: nn.Linear | None = None
        use_spatial = spatial_in_channels is not None and grammar.coordinate_axes is not None
        if use_spatial and not 0 < map_size <= self.vocab_size:
            raise ValueError(f"spatial head: map_size {map_size} must be in 1..{self.vocab_size} (the vocabulary)")
        axes = th.as_tensor(grammar.coordinate_axes, dtype=th.long) if use_spatial else None
        self.register_buffer("axes", axes, persistent=False)
        if use_spatial:
            assert spatial_in_channels is not None
            self.spatial = nn.Sequential(
                nn.Conv2d(spatial_in_channels, spatial_dim, kernel_size=3, padding=1),
                nn.ReLU(),
                nn.Conv2d(spatial_dim, spatial_dim, kernel_size=3, padding=1),
                nn.ReLU(),
            )
            self.query = nn.Linear(hidden_dim, spatial_dim)
            nn.init.orthogonal_(self.query.weight, gain=0.01)  # near-uniform coordinates at first, like the head
            nn.init.zeros_(self.query.bias)

    # ------------------------------------------------------------------ spatial coordinate head
    def spatial_features(self, obs: Any) -> th.Tensor | None:
        """``(B, D, N, N)`` full-resolution features of the image the coordinate tokens index, or None."""
        if self.spatial is None or not isinstance(obs, dict) or self.spatial_key not in obs:
            return None
        return self.spatial(obs[self.spatial_key].float() * self.spatial_scale)

    def _coordinate_logits(self, out: th.Tensor, spatial: th.Tensor, states: th.Tensor, last_x: th.Tensor) -> th.Tensor:
        """Logits to add to tokens ``0 … N-1``: ``out`` ``(B, [L,] H)``, ``states``/``last_x`` ``(B, [L])``."""
        assert self.query is not None and self.axes is not None
        q = self.query(out)
        score = th.einsum("blk,bkyx->blyx", q, spatial) if out.dim() == 3 else th.einsum("bk,bkyx->byx", q, spatial)
        along_x = th.logsumexp(score, dim=-2)  # marginal over rows: one logit per column x
        column = last_x.clamp(0, self.map_size - 1)[..., None, None].expand(*score.shape[:-1], 1)
        along_y = score.gather(-1, column).squeeze(-1)  # the column of the x just named: one logit per row y
        axes = self.axes[states].unsqueeze(-1)
        coord = th.where(axes == 0, along_x, th.where(axes == 1, along_y, th.zeros_like(along_x)))
        return nn.functional.pad(coord, (0, self.vocab_size - self.map_size))

    def _next_x(self, states: th.Tensor, tokens: th.Tensor, last_x: th.Tensor) -> th.Tensor:
        """The last column named, after ``tokens`` were emitted in ``states``."""
        if self.axes is None:
            return last_x
        return th.where(self.axes[states] == 0, tokens, last_x)

    # ------------------------------------------------------------------ masks
    def observation_mask(self, obs: Any) -> th.Tensor | None:
        """``(B, R, V)`` bool rows of the observation's mask, or ``None`` when the observation has none."""
        if not isinstance(obs, dict) or self.mask_key not in obs:
            return None
        m = obs[self.mask_key]
        if self.flat_mask_index is not None:
            flat = m.reshape(m.shape[0], -1) > 0
            index = self.flat_mask_index.clamp(min=0).reshape(-1)
            rows = flat[:, index].reshape(m.shape[0], self.length, self.vocab_size)
            return rows & (self.flat_mask_index >= 0)
        return m > 0

    def _row_mask(self, obs_mask: th.Tensor | None, states: th.Tensor) -> th.Tensor:
        """Grammar AND observation mask for automaton ``states`` of any shape ``(B, ...)`` → ``(B, ..., V)``."""
        allowed = self.allowed[states]
        if obs_mask is None:
            return allowed
        rows = self.mask_rows[states]
        padded = th.cat([obs_mask, th.ones_like(obs_mask[:, :1])], dim=1)  # row -1 → the all-ones row
        rows = th.where(rows < 0, th.full_like(rows, padded.shape[1] - 1), rows)
        flat_rows = rows.reshape(rows.shape[0], -1)
        picked = padded.gather(1, flat_rows.unsqueeze(-1).expand(-1, -1, self.vocab_size))
        return allowed & picked.reshape(*rows.shape, self.vocab_size)

    # ------------------------------------------------------------------ evaluation (one teacher-forced pass)
    def evaluate(
        self, latent: th.Tensor, obs_mask: th.Tensor | None, actions: th.Tensor, spatial: th.Tensor | None = None
    ) -> tuple[th.Tensor, th.Tensor]:
        """Log-probability and entropy (sum of conditional entropies) of GIVEN sentences ``(B, L)``."""
        token_log_p, entropy = self.per_token(latent, obs_mask, actions, spatial)
        return token_log_p.sum(dim=1), entropy.sum(dim=1)

    def per_token(
        self, latent: th.Tensor, obs_mask: th.Tensor | None, actions: th.Tensor, spatial: th.Tensor | None = None
    ) -> tuple[th.Tensor, th.Tensor]:
        """``(B, L)`` log-probability of each given token and conditional entropy at each position.

        ``spatial``: :meth:`spatial_features` of the observations (None: no spatial logits).
        """
        tokens = actions.long().clamp(0, self.vocab_size - 1)
        batch = tokens.shape[0]
        state = th.full((batch,), self.initial_state, dtype=th.long, device=tokens.device)
        last_x = th.zeros(batch, dtype=th.long, device=tokens.device)
        states, columns = [], []
        for i in range(self.length):  # a loop over L positions of a (B,) gather, never over the batch
            states.append(state)
            columns.append(last_x)
            last_x = self._next_x(state, tokens[:, i], last_x)
            state = self.transitions[state, tokens[:, i]]
        state_seq = th.stack(states, dim=1)
        allowed = self._row_mask(obs_mask, state_seq)
        bos = th.full((batch, 1), self.vocab_size, dtype=th.long, device=tokens.device)
        inputs = self.embed(th.cat([bos, tokens[:, :-1]], dim=1))
        h0 = th.tanh(self.init(latent)).unsqueeze(0)
        out, _ = self.gru(inputs, h0)
        raw = self.head(out)
        if spatial is not None and self.axes is not None:
            # Only the positions where some sentence names a coordinate (elsewhere the spatial logits are 0).
            where = (self.axes[state_seq] >= 0).any(dim=0).nonzero().squeeze(1)
            if where.numel():
                coord = self._coordinate_logits(out[:, where], spatial, state_seq[:, where], th.stack(columns, 1)[:, where])
                raw = raw.index_add(1, where, coord)
        logits = th.where(allowed, raw, th.full_like(allowed, MASKED_LOGIT, dtype=out.dtype))
        log_p = th.log_softmax(logits, dim=-1)
        token_log_p = log_p.gather(-1, tokens.unsqueeze(-1)).squeeze(-1)
        token_ok = allowed.gather(-1, tokens.unsqueeze(-1)).squeeze(-1)
        forced = allowed.sum(-1) <= 1
        token_log_p = th.where(forced & token_ok, th.zeros_like(token_log_p), token_log_p)
        entropy = -th.where(allowed, log_p.exp() * log_p, th.zeros_like(log_p)).sum(-1)
        entropy = th.where(forced, th.zeros_like(entropy), entropy)
        return token_log_p, entropy

    # ------------------------------------------------------------------ generation (loop over L, batched)
    def sample(
        self,
        latent: th.Tensor,
        obs_mask: th.Tensor | None,
        deterministic: bool = False,
        spatial: th.Tensor | None = None,
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """Sentences ``(B, L)`` with their log-probabilities and entropies, token by token under the masks."""
        batch = latent.shape[0]
        device = latent.device
        state = th.full((batch,), self.initial_state, dtype=th.long, device=device)
        prev = th.full((batch,), self.vocab_size, dtype=th.long, device=device)
        last_x = th.zeros(batch, dtype=th.long, device=device)
        h = th.tanh(self.init(latent)).unsqueeze(0)
        tokens, log_prob, entropy = [], th.zeros(batch, device=device), th.zeros(batch, device=device)
        for _ in range(self.length):
            out, h = self.gru(self.embed(prev).unsqueeze(1), h)
            allowed = self._row_mask(obs_mask, state)
            raw = self.head(out[:, 0])
            if spatial is not None and self.axes is not None and bool((self.axes[state] >= 0).any()):
                raw = raw + self._coordinate_logits(out[:, 0], spatial, state, last_x)
            logits = th.where(allowed, raw, th.full_like(allowed, MASKED_LOGIT, dtype=out.dtype))
            log_p = th.log_softmax(logits, dim=-1)
            if deterministic:
                tok = logits.argmax(dim=-1)
            else:
                tok = th.distributions.Categorical(logits=logits).sample()
            forced = allowed.sum(-1) <= 1
            step_lp = log_p.gather(-1, tok.unsqueeze(-1)).squeeze(-1)
            step_ent = -th.where(allowed, log_p.exp() * log_p, th.zeros_like(log_p)).sum(-1)
            log_prob = log_prob + th.where(forced, th.zeros_like(step_lp), step_lp)
            entropy = entropy + th.where(forced, th.zeros_like(step_ent), step_ent)
            tokens.append(tok)
            last_x = self._next_x(state, tok, last_x)
            state = self.transitions[state, tok]
            prev = tok
        return th.stack(tokens, dim=1), log_prob, entropy


class TokenSentenceDistribution:
    """The policy's action distribution for one batch of states (SB3's ``Distribution`` calling convention).

    ``log_prob`` and ``entropy`` are evaluated along the given (or last sampled) sentences; see the module doc.
    """

    def __init__(
        self, decoder: TokenDecoder, latent: th.Tensor, obs_mask: th.Tensor | None, spatial: th.Tensor | None = None
    ) -> None:
        self.decoder = decoder
        self.latent = latent
        self.obs_mask = obs_mask
        self.spatial = spatial
        self._last_entropy: th.Tensor | None = None

    def get_actions(self, deterministic: bool = False) -> th.Tensor:
        actions, _, self._last_entropy = self.decoder.sample(self.latent, self.obs_mask, deterministic, self.spatial)
        return actions

    def sample(self) -> th.Tensor:
        return self.get_actions(False)

    def mode(self) -> th.Tensor:
        return self.get_actions(True)

    def log_prob(self, actions: th.Tensor) -> th.Tensor:
        log_prob, self._last_entropy = self.decoder.evaluate(self.latent, self.obs_mask, actions, self.spatial)
        return log_prob

    def entropy(self) -> th.Tensor | None:
        return self._last_entropy
