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

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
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
        self.spatial_dim = spatial_dim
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
    def _spatial_forward(self, image: th.Tensor) -> th.Tensor:
        # channels-last: oneDNN (and cuDNN) run these small full-resolution convolutions about 2x faster in NHWC, and
        # the (B, N, N, D) layout makes the score maps one batched matrix product over a free view (no copy).
        assert self.spatial is not None
        return self.spatial(image.float().mul(self.spatial_scale).contiguous(memory_format=th.channels_last))

    def spatial_features(self, obs: Any, rows: th.Tensor | None = None) -> th.Tensor | None:
        """``(B, D, N, N)`` full-resolution features of the image the coordinate tokens index, or None.

        :param rows: ``(B,)`` bool, the rows that need them (e.g. :meth:`coordinate_rows`); the others hold zeros
        """
        if self.spatial is None or not isinstance(obs, dict) or self.spatial_key not in obs:
            return None
        image = obs[self.spatial_key]
        if rows is None:
            return self._spatial_forward(image)
        index = rows.nonzero().squeeze(1)
        n = image.shape[-1]
        computed = self._spatial_forward(image[index])
        features = computed.new_zeros((image.shape[0], self.spatial_dim, n, n))
        return features.index_put((index,), computed) if index.numel() else features

    def compact_spatial_features(self, obs: Any, rows: th.Tensor) -> tuple[th.Tensor, th.Tensor] | None:
        """:meth:`spatial_features` of the ``rows`` only, ``(R, D, N, N)``, and each row's index into them ``(B,)``.

        The index is -1 for the rows left out. Nothing is written for those rows (no zero-filled ``(B, D, N, N)``
        tensor, whose fill and gradient cost as much as the convolutions); :meth:`per_token` reads the features
        through the index (``spatial_index``).
        """
        if self.spatial is None or not isinstance(obs, dict) or self.spatial_key not in obs:
            return None
        index = rows.nonzero().squeeze(1)
        where = th.full(rows.shape, -1, dtype=th.long, device=rows.device)
        where = where.index_put((index,), th.arange(index.numel(), device=rows.device))
        return self._spatial_forward(obs[self.spatial_key][index]), where

    def _coordinate_logits(self, out: th.Tensor, spatial: th.Tensor, states: th.Tensor, last_x: th.Tensor) -> th.Tensor:
        """Logits to add to tokens ``0 … N-1`` at B positions: ``out`` ``(B, H)``, ``spatial`` ``(B, D, N, N)``."""
        assert self.query is not None
        score = th.einsum("bk,bkyx->byx", self.query(out), spatial)
        return self._coordinate_from_score(score, states, last_x)

    def _coordinate_logits_at(
        self, out: th.Tensor, spatial: th.Tensor, spatial_rows: th.Tensor, states: th.Tensor, last_x: th.Tensor
    ) -> th.Tensor:
        """:meth:`_coordinate_logits` at K positions whose features are rows ``spatial_rows`` ``(K,)`` of ``spatial``.

        Gathering ``spatial[spatial_rows]`` copies ``(K, D, N, N)`` (K: 2-3 coordinates per sentence) and its gradient
        scatters that back into a zero-filled tensor; instead the queries are laid out ``(R, P, D)`` (P: the most
        coordinates a row has) and every score map comes from one ``bmm`` against the features, read in place.
        """
        assert self.query is not None
        query = self.query(out)
        k, d, n = query.shape[0], self.spatial_dim, self.map_size
        order = th.argsort(spatial_rows, stable=True)
        ranked = spatial_rows[order]
        rank = th.arange(k, device=query.device) - th.searchsorted(ranked, ranked)  # place among the row's coordinates
        slot = th.empty_like(spatial_rows).index_put((order,), rank)
        slots = int(slot.max()) + 1
        queries = query.new_zeros((spatial.shape[0], slots, d)).index_put((spatial_rows, slot), query)
        cells = spatial.permute(0, 2, 3, 1).reshape(spatial.shape[0], n * n, d)  # [y * N + x]; a view when channels-last
        score = th.bmm(queries, cells.transpose(1, 2))[spatial_rows, slot].view(k, n, n)
        return self._coordinate_from_score(score, states, last_x)

    def _coordinate_from_score(self, score: th.Tensor, states: th.Tensor, last_x: th.Tensor) -> th.Tensor:
        """Token logits from ``(B, N, N)`` score maps ``s(y, x)``: the column marginal for x, the named column for y."""
        assert self.axes is not None
        along_x = th.logsumexp(score, dim=-2)  # marginal over rows: one logit per column x
        column = last_x.clamp(0, self.map_size - 1)[:, None, None].expand(-1, self.map_size, 1)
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

    @staticmethod
    def _with_open_row(obs_mask: th.Tensor | None) -> th.Tensor | None:
        """The mask rows ``(B, R, V)`` plus a last all-ones row, which mask row -1 ("none") then indexes."""
        return None if obs_mask is None else th.cat([obs_mask, th.ones_like(obs_mask[:, :1])], dim=1)

    def _row_mask(self, open_mask: th.Tensor | None, states: th.Tensor) -> th.Tensor:
        """Grammar AND observation mask (:meth:`_with_open_row`) for automaton ``states`` ``(B, ...)`` → ``(B, ..., V)``."""
        allowed = self.allowed[states]
        if open_mask is None:
            return allowed
        batch = th.arange(states.shape[0], device=states.device).reshape(-1, *([1] * (states.dim() - 1)))
        return allowed & open_mask[batch, self.mask_rows[states]]

    # ------------------------------------------------------------------ evaluation (one teacher-forced pass)
    def evaluate(
        self,
        latent: th.Tensor,
        obs_mask: th.Tensor | None,
        actions: th.Tensor,
        spatial: th.Tensor | None = None,
        walked: tuple[th.Tensor, th.Tensor] | None = None,
        spatial_index: th.Tensor | None = None,
    ) -> tuple[th.Tensor, th.Tensor]:
        """Log-probability and entropy (sum of conditional entropies) of GIVEN sentences ``(B, L)``."""
        token_log_p, entropy = self.per_token(latent, obs_mask, actions, spatial, walked=walked, spatial_index=spatial_index)
        assert entropy is not None
        return token_log_p.sum(dim=1), entropy.sum(dim=1)

    def log_prob(
        self,
        latent: th.Tensor,
        obs_mask: th.Tensor | None,
        actions: th.Tensor,
        spatial: th.Tensor | None = None,
        walked: tuple[th.Tensor, th.Tensor] | None = None,
        spatial_index: th.Tensor | None = None,
    ) -> th.Tensor:
        """Log-probability of GIVEN sentences ``(B, L)`` alone (what the IOBC term needs; no entropy computed)."""
        return self.per_token(latent, obs_mask, actions, spatial, False, walked, spatial_index)[0].sum(dim=1)

    def walk(self, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """The automaton state before each token of ``(B, L)`` sentences, and the last column ``x`` named before it."""
        tokens = actions.long().clamp(0, self.vocab_size - 1)
        state = th.full(tokens.shape[:1], self.initial_state, dtype=th.long, device=tokens.device)
        last_x = th.zeros_like(state)
        states, columns = [], []
        for i in range(self.length):  # a loop over L positions of a (B,) gather, never over the batch
            states.append(state)
            columns.append(last_x)
            last_x = self._next_x(state, tokens[:, i], last_x)
            state = self.transitions[state, tokens[:, i]]
        return th.stack(states, dim=1), th.stack(columns, dim=1)

    def coordinate_rows(self, states: th.Tensor) -> th.Tensor:
        """``(B,)`` bool: the sentences that name a map coordinate (only they need :meth:`spatial_features`).

        ``states``: the ``(B, L)`` automaton states of the sentences, the first result of :meth:`walk`.
        """
        if self.axes is None:
            return th.zeros(states.shape[:1], dtype=th.bool, device=states.device)
        return (self.axes[states] >= 0).any(dim=1)

    def per_token(
        self,
        latent: th.Tensor,
        obs_mask: th.Tensor | None,
        actions: th.Tensor,
        spatial: th.Tensor | None = None,
        with_entropy: bool = True,
        walked: tuple[th.Tensor, th.Tensor] | None = None,
        spatial_index: th.Tensor | None = None,
    ) -> tuple[th.Tensor, th.Tensor | None]:
        """``(B, L)`` log-probability of each given token and conditional entropy at each position.

        ``spatial``: :meth:`spatial_features` of the observations (None: no spatial logits); only the rows of
        sentences that name a coordinate are read. ``with_entropy=False`` skips the entropy (returned as None).
        ``walked``: :meth:`walk` of ``actions``, when the caller has it already. ``spatial_index``: ``(B,)``, the
        row of ``spatial`` that holds each sentence's features (:meth:`compact_spatial_features`; default: its own
        row); it must be valid for every sentence that names a coordinate.
        """
        tokens = actions.long().clamp(0, self.vocab_size - 1)
        batch = tokens.shape[0]
        state_seq, column_seq = self.walk(tokens) if walked is None else walked
        allowed = self._row_mask(self._with_open_row(obs_mask), state_seq)
        token_ok = allowed.gather(-1, tokens.unsqueeze(-1)).squeeze(-1)
        forced = allowed.sum(-1) <= 1
        # A position where the automaton and the masks allow one token, and the sentence holds it, adds exactly 0 to
        # the log-probability and the entropy: only the other ("free") positions are computed, and the GRU runs only up
        # to a sentence's last free position. Most of the L positions are padding.
        free = ~(forced & token_ok)
        position = th.arange(1, self.length + 1, device=tokens.device)
        lengths = th.where(free, position, th.zeros_like(position)).amax(dim=1)  # 0: nothing free in the sentence
        steps = max(int(lengths.max()), 1)
        bos = th.full((batch, 1), self.vocab_size, dtype=th.long, device=tokens.device)
        inputs = self.embed(th.cat([bos, tokens[:, : steps - 1]], dim=1))
        h0 = th.tanh(self.init(latent)).unsqueeze(0)
        # Dense GRU calls over groups of sentences of similar length (the GRU is causal: a sentence's outputs up to
        # its last free position are those of a packed sequence). One dense call is faster than a packed sequence's
        # per-step autograd nodes, but it runs every sentence to the longest one's length; half the sentences need
        # at most 7 of the 16 steps, so a few groups do a third to a half of the work (docs/benchmarks.md).
        rows_of, cols_of, hidden_of = [], [], []
        for group, group_steps in _length_groups(lengths):
            out = self.gru(inputs[group, :group_steps], h0[:, group])[0]
            r, c = free[group, :group_steps].nonzero(as_tuple=True)
            rows_of.append(group[r])
            cols_of.append(c)
            hidden_of.append(out[r, c])
        if rows_of:
            rows, cols, hidden = th.cat(rows_of), th.cat(cols_of), th.cat(hidden_of)
        else:  # nothing free anywhere: every log-probability and entropy is 0 (but keep the graph's inputs)
            rows, cols = free.nonzero(as_tuple=True)
            hidden = h0[0, :0]
        raw = self.head(hidden)
        if spatial is not None and self.axes is not None:
            at = (self.axes[state_seq[rows, cols]] >= 0).nonzero().squeeze(1)  # free positions naming a coordinate
            if at.numel():
                r, c = rows[at], cols[at]
                where = r if spatial_index is None else spatial_index[r]
                coord = self._coordinate_logits_at(hidden[at], spatial, where, state_seq[r, c], column_seq[r, c])
                raw = raw.index_add(0, at, coord)
        allowed, picked = allowed[rows, cols], tokens[rows, cols].unsqueeze(-1)
        logits = th.where(allowed, raw, th.full_like(allowed, MASKED_LOGIT, dtype=raw.dtype))
        log_p = th.log_softmax(logits, dim=-1)
        zeros = th.zeros((batch, self.length), dtype=raw.dtype, device=raw.device)
        token_log_p = zeros.index_put((rows, cols), log_p.gather(-1, picked).squeeze(-1))
        if not with_entropy:
            return token_log_p, None
        entropy = -th.where(allowed, log_p.exp() * log_p, th.zeros_like(log_p)).sum(-1)
        entropy = th.where(forced[rows, cols], th.zeros_like(entropy), entropy)  # a forced, disallowed token: 0
        return token_log_p, zeros.index_put((rows, cols), entropy)

    # ------------------------------------------------------------------ generation (loop over L, batched)
    def sample(
        self,
        latent: th.Tensor,
        obs_mask: th.Tensor | None,
        deterministic: bool = False,
        spatial: th.Tensor | Callable[[], th.Tensor | None] | None = None,
        with_entropy: bool = True,
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor | None]:
        """Sentences ``(B, L)`` with their log-probabilities and entropies, token by token under the masks.

        ``spatial``: :meth:`spatial_features`, or a function that computes them, called only once some sentence
        reaches a coordinate (so a batch that names no cell never runs the spatial convolutions).
        ``with_entropy=False`` skips the entropy (returned as None): a rollout does not read it.

        Rollouts call this once per vector step on a few rows, where every tensor operation's fixed cost counts
        more than its arithmetic; so each step does as few operations as the mathematics allows (docs/benchmarks.md,
        "The second round"): the GRU's input projection of every token is one table built per call, a (row, state)'s
        allowed tokens and kind one lookup each, the categorical draw the exponential race that ``torch.multinomial``
        runs (the same draws, without its input checks), and once every sentence has reached a state that repeats
        its only token for ever (the padding after the end), the rest of the sentence is filled in without stepping.
        """
        batch = latent.shape[0]
        device = latent.device
        length, vocab = self.length, self.vocab_size
        open_mask = self._with_open_row(obs_mask)
        table = self.allowed.expand(batch, -1, -1) if open_mask is None else self.allowed & open_mask[:, self.mask_rows]
        num_states = table.shape[1]
        # Per (row, state), flattened: the allowed tokens, the first allowed one, and a kind: 0 several tokens allowed
        # (or none), 1 exactly one, 2 exactly one that leads back to the same state (settled: it repeats for ever).
        allowed_of = table.reshape(batch * num_states, vocab)
        counts = allowed_of.sum(-1)
        only = table.to(th.uint8).argmax(-1)  # (B, S)
        states_ = th.arange(num_states, device=device)
        only_of = only.reshape(-1)
        loops = (self.transitions[states_, only] == states_).reshape(-1)
        kind_of = (counts == 1).to(th.uint8) * (1 + loops.to(th.uint8))
        forced_of = counts <= 1
        base = th.arange(batch, device=device) * num_states
        state = th.full((batch,), self.initial_state, dtype=th.long, device=device)
        last_x = th.zeros(batch, dtype=th.long, device=device)
        is_x = None if self.axes is None else self.axes == 0
        is_coordinate = None if self.axes is None else self.axes >= 0
        h = th.tanh(self.init(latent))
        gru: Any = self.gru
        # The GRU cell's input gates of every token id (and begin-of-sentence): one matrix product per call.
        input_gates = nn.functional.linear(self.embed.weight, gru.weight_ih_l0, gru.bias_ih_l0)
        hidden_weight, hidden_bias = gru.weight_hh_l0, gru.bias_hh_l0
        # GRU inputs not consumed yet (the previous tokens; first the begin-of-sentence index). Where every sentence
        # of the batch has exactly one allowed token, that token adds 0 to the log-probability and the entropy and
        # needs no logits: the GRU skips the step and catches up over these inputs when logits are next needed.
        pending = [th.full((batch,), vocab, dtype=th.long, device=device)]
        tokens: list[th.Tensor] = []
        log_prob = th.zeros(batch, device=device)
        entropy = th.zeros(batch, device=device) if with_entropy else None
        zero, masked = log_prob.new_zeros(()), log_prob.new_full((), MASKED_LOGIT)  # made once, not per step
        for _ in range(length):
            at = base + state
            kind = int(kind_of[at].min())
            if kind == 2:  # every sentence repeats one token from here on: nothing left to draw
                tokens.extend([only_of[at]] * (length - len(tokens)))
                break
            if kind == 1:  # one allowed token in every sentence: no logits, no draw
                tok = only_of[at]
            else:
                for previous in pending:  # one GRU cell step per input (the GRU's own weights and math)
                    h = _gru_step(input_gates[previous], h, hidden_weight, hidden_bias)
                pending = []
                raw = self.head(h)
                if spatial is not None and is_coordinate is not None and bool(is_coordinate[state].any()):
                    spatial = spatial() if callable(spatial) else spatial
                    if spatial is not None:
                        raw = raw + self._coordinate_logits(h, spatial, state, last_x)
                logits = th.where(allowed_of[at], raw, masked)
                log_p = th.log_softmax(logits, dim=-1)
                p = log_p.exp()  # exactly 0 on masked tokens (exp of -1e9), so they add nothing below
                tok = logits.argmax(dim=-1) if deterministic else _categorical(p)
                forced = forced_of[at]
                log_prob = log_prob + th.where(forced, zero, log_p.gather(1, tok[:, None])[:, 0])
                if entropy is not None:
                    entropy = entropy - th.where(forced, zero, th.linalg.vecdot(p, log_p))
            tokens.append(tok)
            pending.append(tok)
            if is_x is not None:
                last_x = th.where(is_x[state], tok, last_x)
            state = self.transitions[state, tok]
        return th.stack(tokens, dim=1), log_prob, entropy


def _gru_step(input_gates: th.Tensor, h: th.Tensor, hidden_weight: th.Tensor, hidden_bias: th.Tensor) -> th.Tensor:
    """``torch.gru_cell`` from precomputed input gates ``W_ih x + b_ih``, in as few operations as its formula
    allows: ``r, z = σ(i_rz + h_rz)``, ``n = tanh(i_n + r * h_n)``, ``h' = n + z (h - n)``."""
    hidden_gates = th.addmm(hidden_bias, h, hidden_weight.t())
    size = h.shape[1]
    reset_update = th.sigmoid(input_gates[:, : 2 * size] + hidden_gates[:, : 2 * size])
    new = th.tanh(th.addcmul(input_gates[:, 2 * size :], reset_update[:, :size], hidden_gates[:, 2 * size :]))
    return th.lerp(new, h, reset_update[:, size:])


def _categorical(p: th.Tensor) -> th.Tensor:
    """One draw per row of ``p`` ``(B, V)``: ``argmax p / E`` with ``E ~ Exp(1)``, the race ``torch.multinomial``
    runs for one sample (the same draws from the same generator), without its per-call input checks."""
    return (p / th.empty_like(p).exponential_()).argmax(dim=-1)


GROUP_STEP_COST = 16  # the fixed cost of one more GRU step in a group, in rows' worth of GRU work (measured on CPU)


def _length_groups(lengths: th.Tensor, step_cost: int = GROUP_STEP_COST) -> list[tuple[th.Tensor, int]]:
    """Rows grouped by length for the teacher-forced GRU: ``[(rows, steps), ...]``, rows of length 0 left out.

    The grouping minimizes ``sum(len(rows) * steps + step_cost * steps)`` over the groups (a dynamic programme over
    the at most L distinct lengths): each group costs its rows' GRU work up to its longest row, plus a fixed cost per
    step of one more call.
    """
    counts = th.bincount(lengths, minlength=1).tolist()
    present = [n for n in range(1, len(counts)) if counts[n]]
    if not present:
        return []
    below = [0] * (len(present) + 1)  # rows of the first k present lengths
    for k, n in enumerate(present):
        below[k + 1] = below[k] + counts[n]
    best = [0.0] + [float("inf")] * len(present)  # best[k]: cost of grouping the first k present lengths
    cut = [0] * (len(present) + 1)
    for k in range(1, len(present) + 1):
        steps = present[k - 1]
        for j in range(k):
            cost = best[j] + (below[k] - below[j] + step_cost) * steps
            if cost < best[k]:
                best[k], cut[k] = cost, j
    bounds, k = [], len(present)
    while k:
        bounds.append((present[cut[k] - 1] if cut[k] else 0, present[k - 1]))
        k = cut[k]
    return [(((lengths > low) & (lengths <= high)).nonzero().squeeze(1), high) for low, high in reversed(bounds)]


class TokenSentenceDistribution:
    """The policy's action distribution for one batch of states (SB3's ``Distribution`` calling convention).

    ``log_prob`` and ``entropy`` are evaluated along the given (or last sampled) sentences; see the module doc.
    ``obs``: the observations, from which the spatial head's features are computed when (and where) needed.
    """

    def __init__(self, decoder: TokenDecoder, latent: th.Tensor, obs_mask: th.Tensor | None, obs: Any = None) -> None:
        self.decoder = decoder
        self.latent = latent
        self.obs_mask = obs_mask
        self.obs = obs
        self._last_entropy: th.Tensor | None = None

    def get_actions(self, deterministic: bool = False) -> th.Tensor:
        spatial = partial(self.decoder.spatial_features, self.obs)  # computed once a sentence names a cell
        actions, _, self._last_entropy = self.decoder.sample(self.latent, self.obs_mask, deterministic, spatial)
        return actions

    def sample(self) -> th.Tensor:
        return self.get_actions(False)

    def mode(self) -> th.Tensor:
        return self.get_actions(True)

    def log_prob(self, actions: th.Tensor) -> th.Tensor:
        walked = self.decoder.walk(actions)
        compact = self.decoder.compact_spatial_features(self.obs, self.decoder.coordinate_rows(walked[0]))
        spatial, index = (None, None) if compact is None else compact
        log_prob, self._last_entropy = self.decoder.evaluate(self.latent, self.obs_mask, actions, spatial, walked, index)
        return log_prob

    def entropy(self) -> th.Tensor | None:
        return self._last_entropy
