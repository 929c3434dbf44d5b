"""The command language (paper §3.3): vocabulary, grammar, its automaton, token masks, parser and text form.

This module is the ONE definition of the language. The env's parser, the observation's ``token_mask``, the
policy's grammar automaton (through :class:`TokenGrammar`, read by duck typing) and the docs' grammar table
(``docs/gen_tables.py``) are all derived from :data:`RULES`.

Grammar (one command; commands are joined by ``<colon>``, the sentence is padded with ``<colon>`` to length L;
a ``<colon>`` where a command could begin ends the sentence, so everything after it is padding)::

    own_entity OWN move x NUM y NUM
    own_entity OWN move left|right
    own_entity OWN attack enemy_entity ENEMY [left|right]
    own_entity OWN observe|scan|hide|recharge
    drop artillery|attack_helicopter|close_air_support|mines x NUM y NUM

The automaton protocol (what ``sb3_iobc`` reads, without importing this package) is documented on
:class:`TokenGrammar`.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterator
from dataclasses import dataclass

import numba
import numpy as np
from gymnasium import spaces

from relegsim_env.core.levels import MAX_ENEMY_UNITS, MAX_OWN_UNITS, SUPPORT_NAMES
from relegsim_env.core.rules import ALIVE
from relegsim_env.core.sim import Command, DropCommand, Simulation, UnitCommand
from relegsim_env.errors import ActionError, ReLeGSimError, integer

WORDS: tuple[str, ...] = (
    "x",
    "y",
    "left",
    "right",
    "attack",
    "move",
    "observe",
    "scan",
    "hide",
    "recharge",
    "drop",
    "own_entity",
    "enemy_entity",
    "artillery",
    "attack_helicopter",
    "close_air_support",
    "mines",
    "<colon>",
)
COLON = "<colon>"
MIN_SENTENCE_LENGTH = 7  # one full move command: own_entity N move x X y Y
# An order for every own unit (7 tokens at most) and a call of every support asset (6 tokens) in one step, with
# their separators, take 8 * 8 + 4 * 7 - 1 = 91 tokens; longer sentences only add padding (and automaton states).
MAX_SENTENCE_LENGTH = 128
STANCE_VERBS = ("observe", "scan", "hide", "recharge")
SIDES = ("left", "right")

# Base grammar states.
START, OWN, VERB, MOVE_ARG, X_VAL, Y_KW, Y_VAL, ENEMY_KW, ENEMY_VAL, SIDE_OPT, END, SUPPORT, DROP_X, DONE, REJECT = range(15)
STATE_NAMES = (
    "START", "OWN", "VERB", "MOVE_ARG", "X_VAL", "Y_KW", "Y_VAL", "ENEMY_KW", "ENEMY_VAL", "SIDE_OPT", "END", "SUPPORT",
    "DROP_X", "DONE", "REJECT",
)  # fmt: skip
ACCEPTING = (START, SIDE_OPT, END, DONE)

# Rows of the observation's token_mask: one per kind of slot.
MASK_ROWS = ("command", "own_index", "verb", "enemy_index", "support", "coordinate", "keyword")
ROW_COMMAND, ROW_OWN, ROW_VERB, ROW_ENEMY, ROW_SUPPORT, ROW_COORD, ROW_KEYWORD = range(len(MASK_ROWS))
STATE_ROW = {
    START: ROW_COMMAND, OWN: ROW_OWN, VERB: ROW_VERB, MOVE_ARG: ROW_KEYWORD, X_VAL: ROW_COORD, Y_KW: ROW_KEYWORD,
    Y_VAL: ROW_COORD, ENEMY_KW: ROW_KEYWORD, ENEMY_VAL: ROW_ENEMY, SIDE_OPT: ROW_KEYWORD, END: ROW_KEYWORD,
    SUPPORT: ROW_SUPPORT, DROP_X: ROW_KEYWORD, DONE: ROW_KEYWORD, REJECT: ROW_KEYWORD,
}  # fmt: skip

# THE grammar: (state, tokens, next state). "NUM_OWN", "NUM_ENEMY", "NUM" stand for number tokens.
RULES: tuple[tuple[int, tuple[str, ...], int], ...] = (
    (START, ("own_entity",), OWN),
    (START, ("drop",), SUPPORT),
    (START, (COLON,), DONE),  # a <colon> where a command could begin ends the sentence: the rest is padding
    (OWN, ("NUM_OWN",), VERB),
    (VERB, ("move",), MOVE_ARG),
    (VERB, ("attack",), ENEMY_KW),
    (VERB, STANCE_VERBS, END),
    (MOVE_ARG, ("x",), X_VAL),
    (MOVE_ARG, SIDES, END),
    (X_VAL, ("NUM",), Y_KW),
    (Y_KW, ("y",), Y_VAL),
    (Y_VAL, ("NUM",), END),
    (ENEMY_KW, ("enemy_entity",), ENEMY_VAL),
    (ENEMY_VAL, ("NUM_ENEMY",), SIDE_OPT),
    (SIDE_OPT, SIDES, END),
    (SIDE_OPT, (COLON,), START),
    (END, (COLON,), START),
    (SUPPORT, SUPPORT_NAMES, DROP_X),
    (DROP_X, ("x",), X_VAL),
    (DONE, (COLON,), DONE),
    (REJECT, (COLON,), REJECT),
)


@numba.njit(cache=True)
def _split_commands(
    ids: np.ndarray, mask: np.ndarray, allowed: np.ndarray, nxt: np.ndarray, state_rows: np.ndarray, colon: int
) -> np.ndarray:
    """Split a sentence at ``<colon>`` tokens and check each command: rows ``(start, end, ok)``.

    A command is ok when every token is allowed by the base grammar (``allowed`` / ``nxt``, from ``START``) and by
    the token mask's row for its state, and it ends in a complete state (``SIDE_OPT`` or ``END``).
    """
    out = np.zeros((ids.shape[0] + 1, 3), dtype=np.int64)
    n_out, start, state, ok = 0, 0, START, True
    for i in range(ids.shape[0] + 1):
        t = ids[i] if i < ids.shape[0] else colon
        if t == colon:
            if i > start:
                out[n_out, 0], out[n_out, 1] = start, i
                out[n_out, 2] = 1 if ok and (state == SIDE_OPT or state == END) else 0
                n_out += 1
            start, state, ok = i + 1, START, True
        elif ok:
            if t < 0 or t >= allowed.shape[1] or state == REJECT or not (allowed[state, t] and mask[state_rows[state], t]):
                ok = False
            else:
                state = nxt[state, t]
    return out[:n_out]


@numba.njit(cache=True)
def _walk_is_valid(
    ids: np.ndarray, mask: np.ndarray, allowed: np.ndarray, transitions: np.ndarray, rows: np.ndarray, state: int
) -> bool:
    """Walk the positional automaton from ``state``: every token must be allowed there by the grammar and by the
    token mask's row of that state."""
    for i in range(ids.shape[0]):
        t = ids[i]
        if t < 0 or t >= allowed.shape[1] or not (allowed[state, t] and mask[rows[state], t]):
            return False
        state = transitions[state, t]
    return True


class Vocabulary:
    """The paper's tokens for a map of ``map_size`` cells a side: ``0 … N-1`` then :data:`WORDS`.

    ``vocab[word]`` is a word's token id; iterating gives the words in token order; ``word in vocab`` tests one.
    """

    def __init__(self, map_size: int = 64) -> None:
        map_size = integer("map_size", map_size)
        if map_size < max(MAX_OWN_UNITS, MAX_ENEMY_UNITS):
            raise ReLeGSimError(f"map_size {map_size} is too small to number {MAX_ENEMY_UNITS} units")
        self.map_size = map_size
        self.tokens: tuple[str, ...] = tuple(str(i) for i in range(map_size)) + WORDS
        self.index = {t: i for i, t in enumerate(self.tokens)}
        self.colon = self.index[COLON]

    def __len__(self) -> int:
        return len(self.tokens)

    def __getitem__(self, word: str) -> int:
        """The token id of ``word`` (``KeyError`` for a word outside the vocabulary)."""
        return self.index[word]

    def __iter__(self) -> Iterator[str]:
        """The words in token order (without it, ``list(vocab)`` would call ``vocab[0]``, ``vocab[1]``, ...)."""
        return iter(self.tokens)

    def __contains__(self, word: object) -> bool:
        return isinstance(word, str) and word in self.index  # words are strings; anything else is no word

    def __repr__(self) -> str:
        return f"Vocabulary(map_size={self.map_size}, tokens={len(self.tokens)})"


@dataclass
class TokenGrammar:
    """A sentence grammar as a finite automaton that a policy can run in batch.

    This is the duck-typed protocol ``sb3_iobc`` reads from ``action_space.token_grammar``:

    :param num_states: number of automaton states ``S``
    :param initial_state: the state before the first token
    :param transitions: ``(S, V)`` int64, the state after emitting each token
    :param allowed: ``(S, V)`` bool, the tokens the grammar allows in each state (never all False)
    :param mask_rows: ``(S,)`` int64, which row of ``obs[mask_key]`` further restricts each state (-1: none)
    :param mask_key: observation key of the ``(K, V)`` state-dependent token mask
    :param vocabulary: the token strings, for logs
    :param base_state: ``(S,)`` the grammar state each automaton state stands for (states here are
        ``position x grammar state`` so that every path of length L ends in a complete sentence)
    :param coordinate_axes: optional ``(S,)`` int64: 0 where the state's token is a map column ``x``, 1 where it is
        a map row ``y``, -1 elsewhere; in those states token ``k`` (``0 <= k < N``) names cell ``k`` of
        ``obs[spatial_key]``, a ``(C, N, N)`` image indexed ``[channel, y, x]``. A policy may read these tokens
        off the image (see ``sb3_iobc``'s spatial coordinate head)
    :param spatial_key: observation key of that image
    """

    num_states: int
    initial_state: int
    transitions: np.ndarray
    allowed: np.ndarray
    mask_rows: np.ndarray
    mask_key: str
    vocabulary: tuple[str, ...]
    base_state: np.ndarray
    coordinate_axes: np.ndarray | None = None
    spatial_key: str | None = None


class TokenActionSpace(spaces.MultiDiscrete):
    """``MultiDiscrete([V] * L)`` that carries its grammar in ``token_grammar`` (see :class:`TokenGrammar`)."""

    def __init__(self, grammar: TokenGrammar, sentence_length: int, seed: int | np.random.Generator | None = None) -> None:
        super().__init__(np.full(sentence_length, len(grammar.vocabulary), dtype=np.int64), seed=seed)
        self.token_grammar = grammar

    def __repr__(self) -> str:
        return f"TokenActionSpace(V={len(self.token_grammar.vocabulary)}, L={len(self.nvec)})"


class Language:
    """Everything about sentences for one map size and sentence length.

    :param map_size: cells per side (numbers ``0 … map_size-1`` are tokens)
    :param sentence_length: fixed sentence length L, :data:`MIN_SENTENCE_LENGTH` .. :data:`MAX_SENTENCE_LENGTH`
        (default 16 fits two of the longest commands)
    """

    def __init__(self, map_size: int = 64, sentence_length: int = 16) -> None:
        sentence_length = integer("sentence_length", sentence_length, MIN_SENTENCE_LENGTH, MAX_SENTENCE_LENGTH)
        self.vocab = vocab = Vocabulary(map_size)
        self.length = sentence_length
        V, B = len(vocab), len(STATE_NAMES)
        self.base_next = np.full((B, V), REJECT, dtype=np.int64)
        for state, tokens, nxt in RULES:
            for tok in tokens:
                for t in self._expand(tok):
                    self.base_next[state, t] = nxt
        self.base_allowed = self.base_next != REJECT
        self.base_allowed[REJECT, vocab.colon] = True
        self._state_rows = np.array([STATE_ROW[b] for b in range(B)], dtype=np.int64)
        self.min_remaining = self._min_remaining()
        self.grammar = self._positional_automaton()
        self._mask_cache: dict[tuple[bytes, bytes, tuple[bool, ...]], np.ndarray] = {}
        self.action_space = TokenActionSpace(self.grammar, sentence_length)
        self.num_mask_rows = len(MASK_ROWS)

    def _expand(self, tok: str) -> range | list[int]:
        if tok == "NUM":
            return range(self.vocab.map_size)
        if tok == "NUM_OWN":
            return range(MAX_OWN_UNITS)
        if tok == "NUM_ENEMY":
            return range(MAX_ENEMY_UNITS)
        return [self.vocab[tok]]

    def _min_remaining(self) -> np.ndarray:
        """Fewest tokens from each grammar state to a complete sentence (Bellman-Ford over the rules)."""
        B = len(STATE_NAMES)
        best = np.full(B, 10**6, dtype=np.int64)
        for s in ACCEPTING:
            best[s] = 0
        for _ in range(B):
            for state, _tokens, nxt in RULES:
                if state != REJECT:
                    best[state] = min(best[state], 1 + best[nxt])
        return best

    def _positional_automaton(self) -> TokenGrammar:
        L, B, V = self.length, len(STATE_NAMES), len(self.vocab)
        S = (L + 1) * B
        trans = np.zeros((S, V), dtype=np.int64)
        allowed = np.zeros((S, V), dtype=bool)
        rows = np.zeros(S, dtype=np.int64)
        base = np.tile(np.arange(B), L + 1)
        for p in range(L + 1):
            for b in range(B):
                s = p * B + b
                nxt = self.base_next[b]
                trans[s] = min(p + 1, L) * B + nxt
                fits = self.min_remaining[nxt] <= L - p - 1
                allowed[s] = self.base_allowed[b] & fits
                if not allowed[s].any():  # unreachable states (and the last position): padding is always possible
                    allowed[s, self.vocab.colon] = True
                rows[s] = STATE_ROW[b]
        axes = np.where(base == X_VAL, 0, np.where(base == Y_VAL, 1, -1)).astype(np.int64)
        return TokenGrammar(S, START, trans, allowed, rows, "token_mask", self.vocab.tokens, base, axes, "image")

    # ------------------------------------------------------------------ masks
    def token_mask(self, sim: Simulation) -> np.ndarray:
        """``(K, V)`` uint8: which tokens the current state allows in each kind of slot."""
        key = (
            sim.ints[: sim.n_own, ALIVE].tobytes(),
            sim.detected[: len(sim.enemies)].tobytes(),
            tuple(v > 0 for v in sim.support_uses.values()),
        )
        mask = self._mask_cache.get(key)
        if mask is None:  # few distinct states per episode: cache them (read-only copies go out)
            alive = np.flatnonzero(sim.ints[: sim.n_own, ALIVE]).tolist()
            detected = np.flatnonzero(sim.detected[: len(sim.enemies)]).tolist()
            supports = [a for a in SUPPORT_NAMES if sim.support_uses.get(a, 0) > 0]
            mask = self.mask_from(alive, detected, supports)
            mask.setflags(write=False)
            if len(self._mask_cache) > 4096:
                self._mask_cache.clear()
            self._mask_cache[key] = mask
        return mask

    def mask_from(self, alive: list[int], detected: list[int], supports: list[str]) -> np.ndarray:
        """The token mask for living own units ``alive``, detected enemies ``detected`` and usable ``supports``.

        Consistent by construction: a head or verb is allowed only when its argument row has a token, so every
        automaton state reachable under the combined mask allows at least one token (a policy never faces an
        all-masked step). States that the mask makes unreachable (e.g. the enemy index without a detected enemy)
        may have an empty row.
        """
        v = self.vocab
        mask = np.zeros((len(MASK_ROWS), len(v)), dtype=np.uint8)
        mask[ROW_COMMAND, v.colon] = 1
        if alive:
            mask[ROW_COMMAND, v["own_entity"]] = 1
            mask[ROW_OWN, alive] = 1
        if supports:
            mask[ROW_COMMAND, v["drop"]] = 1
            mask[ROW_SUPPORT, [v[a] for a in supports]] = 1
        mask[ROW_VERB, [v["move"], *(v[w] for w in STANCE_VERBS)]] = 1
        if detected:
            mask[ROW_VERB, v["attack"]] = 1
            mask[ROW_ENEMY, detected] = 1
        mask[ROW_COORD, : v.map_size] = 1
        mask[ROW_KEYWORD, :] = 1
        return mask

    def allowed_tokens(self, state: int, token_mask: np.ndarray) -> np.ndarray:
        """The combined mask in automaton ``state``: grammar AND the state's ``token_mask`` row."""
        return self.grammar.allowed[state] & token_mask[self.grammar.mask_rows[state]].astype(bool)

    def is_valid(self, tokens: np.ndarray, token_mask: np.ndarray) -> bool:
        """Whether ``tokens`` is a sentence of length L whose every token passes the combined mask."""
        toks = np.asarray(tokens)
        if toks.shape != (self.length,) or toks.dtype.kind not in "iub":  # a sentence is L integers
            return False
        g = self.grammar
        mask = self._checked_mask(token_mask)
        return bool(_walk_is_valid(toks.astype(np.int64, copy=False), mask, g.allowed, g.transitions, g.mask_rows,
                                   g.initial_state))  # fmt: skip

    def sample(self, rng: np.random.Generator, token_mask: np.ndarray) -> np.ndarray:
        """A uniformly random valid sentence: walk the automaton, drawing each token under the combined mask."""
        g = self.grammar
        out = np.empty(self.length, dtype=np.int64)
        s = g.initial_state
        for i in range(self.length):
            choices = np.flatnonzero(self.allowed_tokens(s, token_mask))
            t = int(choices[rng.integers(len(choices))])
            out[i] = t
            s = int(g.transitions[s, t])
        return out

    # ------------------------------------------------------------------ parsing
    def token_ids(self, tokens: object) -> np.ndarray:
        """A sentence as ``(L,)`` int64 token ids; an entry that names no token reads -1.

        Entries may be integers, bools or floats that hold whole numbers (as a policy's float output may). An
        entry that is negative, at least the vocabulary size, a fraction, NaN, infinite or too large for int64
        names no token; the parser counts the command it spoils as invalid, like any other broken command.

        :param tokens: the sentence, anything ``np.asarray`` reads as an array of shape ``(L,)``
        :raises ActionError: when ``tokens`` is not of shape ``(L,)`` (nothing is flattened or cut: a longer
            sentence would carry more orders than the action space allows), or holds entries that are not numbers
        """
        L, V = self.length, len(self.vocab)
        try:
            toks = np.asarray(tokens)
        except (TypeError, ValueError) as exc:  # ragged nesting, objects numpy cannot hold
            raise ActionError(f"action must be an array of shape ({L},) of token ids; cannot read it: {exc}") from None
        kind = toks.dtype.kind
        if kind not in "biufO":  # strings, complex numbers, dates, records
            hint = " (for text, use the env's language.from_text)" if kind in "US" else ""
            raise ActionError(f"action entries must be token ids (integers), got an array of dtype {toks.dtype}{hint}")
        if toks.shape != (L,):
            raise ActionError(f"action must have shape ({L},) (sentence_length={L} tokens), got shape {toks.shape}")
        if kind == "b":
            return toks.astype(np.int64)
        ids = np.full(L, -1, dtype=np.int64)
        if kind in "iu":
            ok = (toks >= 0) & (toks < V)  # compared in the entries' own type: no wrap-around of huge values
            ids[ok] = toks[ok]
            return ids
        if kind == "f":
            with np.errstate(invalid="ignore"):
                ok = np.isfinite(toks) & (toks >= 0) & (toks < V) & (np.floor(toks) == toks)
            ids[ok] = toks[ok]
            return ids
        for i, entry in enumerate(toks.tolist()):  # objects, e.g. Python ints beyond int64: one by one
            ids[i] = self._object_token(i, entry)
        return ids

    def _object_token(self, position: int, entry: object) -> int:
        """The token id of one entry of an object array (-1: names no token); refuses entries that are no numbers."""
        if isinstance(entry, bool | np.bool_):
            return int(entry)
        if isinstance(entry, numbers.Integral):
            return int(entry) if 0 <= int(entry) < len(self.vocab) else -1
        if isinstance(entry, numbers.Real):
            value = float(entry)
            return int(value) if math.isfinite(value) and value.is_integer() and 0 <= value < len(self.vocab) else -1
        raise ActionError(f"action entry {position} must be a token id (an integer), got {entry!r} ({type(entry).__name__})")

    def _checked_mask(self, token_mask: np.ndarray) -> np.ndarray:
        """``token_mask`` as contiguous uint8 after checking its shape (the compiled walks index it unchecked)."""
        mask = np.ascontiguousarray(token_mask, dtype=np.uint8)
        if mask.shape != (self.num_mask_rows, len(self.vocab)):
            raise ReLeGSimError(f"token_mask must have shape {(self.num_mask_rows, len(self.vocab))}, got {mask.shape}")
        return mask

    def parse(self, tokens: np.ndarray, token_mask: np.ndarray) -> tuple[list[Command], int]:
        """Sentence → commands: each command that breaks the grammar or the mask is skipped and counted.

        No token value makes it raise (see :meth:`token_ids` for entries that name no token); only a ``tokens``
        that is not a sentence of shape ``(L,)`` does, with :class:`~relegsim_env.errors.ActionError` (and a
        ``token_mask`` of the wrong shape, with :class:`~relegsim_env.errors.ReLeGSimError`).

        :return: the valid commands in order, and the number of invalid ones
        """
        ids = self.token_ids(tokens)
        mask = self._checked_mask(token_mask)
        segments = _split_commands(ids, mask, self.base_allowed, self.base_next, self._state_rows, self.vocab.colon)
        commands: list[Command] = []
        invalid = 0
        for start, end, ok in segments.tolist():
            if ok:
                commands.append(self._command([self.vocab.tokens[t] for t in ids[start:end].tolist()]))
            else:
                invalid += 1
        return commands, invalid

    def _command(self, words: list[str]) -> Command:
        """The command of one grammatical, mask-respecting segment of words."""
        if words[0] == "drop":
            return DropCommand(words[1], int(words[3]), int(words[5]))
        unit, verb = int(words[1]), words[2]
        if verb == "move":
            if words[3] == "x":
                return UnitCommand(unit, "move", x=int(words[4]), y=int(words[6]))
            return UnitCommand(unit, "move", side=words[3])
        if verb == "attack":
            return UnitCommand(unit, "attack", enemy=int(words[4]), side=words[5] if len(words) > 5 else None)
        return UnitCommand(unit, verb)

    # ------------------------------------------------------------------ text form
    def to_text(self, tokens: np.ndarray, strip_padding: bool = True) -> str:
        """Tokens → ``"own_entity 2 move x 10 y 40 <colon> ..."`` (trailing padding dropped by default)."""
        words = []
        for t in np.asarray(tokens).reshape(-1).tolist():
            whole = isinstance(t, int) or (isinstance(t, float) and t.is_integer())  # NaN, 2.5, strings: no token
            known = whole and 0 <= t < len(self.vocab)
            words.append(self.vocab.tokens[int(t)] if known else f"<bad:{int(t) if whole else t}>")
        while strip_padding and words and words[-1] == COLON:
            words.pop()
        return " ".join(words)

    def from_text(self, text: str) -> np.ndarray:
        """Text → a padded token sentence of length L. Raises ``ValueError`` naming an unknown word or an overflow."""
        words = text.split()
        if len(words) > self.length:
            raise ValueError(f"sentence has {len(words)} tokens, more than sentence_length={self.length}")
        out = np.full(self.length, self.vocab.colon, dtype=np.int64)
        for i, w in enumerate(words):
            if w not in self.vocab.index:
                raise ValueError(f"unknown token {w!r} at position {i}; numbers are 0..{self.vocab.map_size - 1}")
            out[i] = self.vocab[w]
        return out

    def encode(self, commands: list[Command]) -> np.ndarray:
        """Commands → a padded sentence (as many whole commands as fit; the rest are dropped)."""
        out: list[str] = []
        for cmd in commands:
            words = command_words(cmd)
            extra = len(words) + (1 if out else 0)
            if len(out) + extra > self.length:
                break
            if out:
                out.append(COLON)
            out.extend(words)
        return self.from_text(" ".join(out))


def command_words(cmd: Command) -> list[str]:
    """The words of one command."""
    if isinstance(cmd, DropCommand):
        return ["drop", cmd.asset, "x", str(cmd.x), "y", str(cmd.y)]
    head = ["own_entity", str(cmd.unit)]
    if cmd.verb == "move":
        return [*head, "move", "x", str(cmd.x), "y", str(cmd.y)] if cmd.side is None else [*head, "move", cmd.side]
    if cmd.verb == "attack":
        return [*head, "attack", "enemy_entity", str(cmd.enemy), *([cmd.side] if cmd.side else [])]
    return [*head, cmd.verb]
