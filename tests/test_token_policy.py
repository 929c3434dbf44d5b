"""The autoregressive masked token policy: validity under masks, exact log-probabilities, entropy, learning."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st
from sb3_contrib import RecurrentPPO
from stable_baselines3.common.env_util import make_vec_env

import relegsim_env  # noqa: F401  (registers the envs)
from relegsim_env.core.levels import MAX_ENEMY_UNITS, MAX_OWN_UNITS, SUPPORT_NAMES
from relegsim_env.language import Language
from sb3_iobc import AutoregressiveLstmPolicy, IOBCRecurrentPPO
from sb3_iobc.common.tokens import IMPOSSIBLE_LOG_PROB, GrammarSpec, TokenDecoder
from tests.toy_envs import TokenTargetEnv

LANG = Language(map_size=32, sentence_length=16)


def _decoder(seed: int = 0, spec: GrammarSpec | None = None) -> TokenDecoder:
    th.manual_seed(seed)
    dec = TokenDecoder(8, spec or GrammarSpec.from_action_space(LANG.action_space))
    with th.no_grad():  # a trained-looking, far from uniform head makes the checks meaningful
        dec.head.weight.normal_(0, 1.0)
    return dec


masks = st.builds(
    lambda alive, detected, supports: LANG.mask_from(sorted(alive), sorted(detected), sorted(supports)),
    st.sets(st.integers(0, MAX_OWN_UNITS - 1), min_size=1),
    st.sets(st.integers(0, MAX_ENEMY_UNITS - 1)),
    st.sets(st.sampled_from(SUPPORT_NAMES)),
)


@settings(max_examples=25, deadline=None)
@given(mask=masks, seed=st.integers(0, 10_000))
def test_sampled_sentences_pass_grammar_and_masks(mask: np.ndarray, seed: int) -> None:
    dec = _decoder(seed)
    batch = 200
    obs_mask = th.as_tensor(mask[None].repeat(batch, 0)) > 0
    tokens, _, _ = dec.sample(th.randn(batch, 8), obs_mask)
    for sentence in tokens.numpy():
        assert LANG.is_valid(sentence, mask), LANG.to_text(sentence)
        _commands, invalid = LANG.parse(sentence, mask)
        assert invalid == 0


def test_teacher_forced_log_prob_equals_sampling_log_prob() -> None:
    dec = _decoder(1)
    mask = LANG.mask_from([0, 1, 2], [0, 3], ["artillery"])
    obs_mask = th.as_tensor(mask[None].repeat(512, 0)) > 0
    latent = th.randn(512, 8)
    tokens, lp_sample, ent_sample = dec.sample(latent, obs_mask)
    lp_eval, ent_eval = dec.evaluate(latent, obs_mask, tokens)
    assert th.allclose(lp_sample, lp_eval, atol=1e-5)
    assert th.allclose(ent_sample, ent_eval, atol=1e-5)


def _spatial_decoder(seed: int = 0) -> TokenDecoder:
    th.manual_seed(seed)
    dec = TokenDecoder(8, GrammarSpec.from_action_space(LANG.action_space), spatial_in_channels=3, map_size=32,
                       spatial_dim=4)  # fmt: skip
    with th.no_grad():
        dec.head.weight.normal_(0, 1.0)
        assert dec.query is not None
        dec.query.weight.normal_(0, 1.0)
    return dec


def test_spatial_head_teacher_forced_log_prob_equals_sampling_log_prob() -> None:
    dec = _spatial_decoder(2)
    mask = LANG.mask_from([0, 1, 2], [0], ["artillery", "mines"])
    batch = 512
    obs_mask = th.as_tensor(mask[None].repeat(batch, 0)) > 0
    latent = th.randn(batch, 8)
    spatial = th.randn(batch, 4, 32, 32)
    tokens, lp_sample, ent_sample = dec.sample(latent, obs_mask, spatial=spatial)
    lp_eval, ent_eval = dec.evaluate(latent, obs_mask, tokens, spatial)
    assert th.allclose(lp_sample, lp_eval, atol=1e-4)
    assert th.allclose(ent_sample, ent_eval, atol=1e-4)
    texts = [LANG.to_text(t) for t in tokens.numpy()]
    assert sum(" x " in t for t in texts) > 50  # coordinates were actually drawn through the spatial head
    assert all(LANG.is_valid(t, mask) for t in tokens.numpy())


@pytest.mark.parametrize("spatial_head", [False, True])
def test_one_sentence_at_a_time_skips_forced_steps_exactly(spatial_head: bool) -> None:
    """A batch of one (one env): steps with a single allowed token (``y`` after ``x N``, the padding) skip the GRU
    and catch it up later; the log-probabilities and entropies still equal the teacher-forced pass's."""
    dec = _spatial_decoder(5) if spatial_head else _decoder(5)
    mask = LANG.mask_from([0, 1], [0], ["mines"])
    batch = 64
    obs_mask = th.as_tensor(mask[None].repeat(batch, 0)) > 0
    latent = th.randn(batch, 8)
    spatial = th.randn(batch, 4, 32, 32) if spatial_head else None
    rows = [dec.sample(latent[i : i + 1], obs_mask[:1], spatial=None if spatial is None else spatial[i : i + 1])
            for i in range(batch)]  # fmt: skip
    tokens = th.cat([r[0] for r in rows])
    lp_eval, ent_eval = dec.evaluate(latent, obs_mask, tokens, spatial)
    assert th.allclose(th.cat([r[1] for r in rows]), lp_eval, atol=1e-4)
    assert th.allclose(th.cat([r[2] for r in rows]), ent_eval, atol=1e-4)
    texts = [LANG.to_text(t) for t in tokens.numpy()]
    assert sum(" x " in t for t in texts) > 5, texts  # a forced "y" in mid-sentence, then a free coordinate


def test_spatial_features_of_some_rows_equal_the_full_computation() -> None:
    dec = _spatial_decoder(6)
    assert dec.spatial_key is not None
    obs = {dec.spatial_key: th.randint(0, 256, (5, 3, 32, 32), dtype=th.uint8)}
    full = dec.spatial_features(obs)
    rows = th.tensor([True, False, True, False, False])
    some = dec.spatial_features(obs, rows)
    assert full is not None and some is not None and some.shape == full.shape
    assert th.allclose(some[rows], full[rows], atol=1e-6) and not some[~rows].any()
    move = th.as_tensor(np.stack([LANG.from_text("own_entity 0 move x 3 y 4"), LANG.from_text("own_entity 0 hide")]))
    assert dec.coordinate_rows(dec.walk(move)[0]).tolist() == [True, False]


def test_spatial_head_points_at_the_cell_of_its_score_map() -> None:
    """x is the column marginal of the score map, y the row within the column of the x just named."""
    dec = _spatial_decoder(3)
    assert dec.query is not None
    with th.no_grad():
        dec.head.weight.zero_()
        dec.query.weight.zero_()
        dec.query.bias.copy_(th.tensor([10.0, 0.0, 0.0, 0.0]))
    spatial = th.zeros(1, 4, 32, 32)
    spatial[0, 0, 5, 9] = 5.0  # one hot cell: row y = 5, column x = 9, score 50
    obs_mask = th.as_tensor(LANG.mask_from([0], [], [])[None]) > 0
    latent = th.zeros(1, 8)

    def coordinate_log_probs(text: str) -> tuple[float, float]:
        with th.no_grad():
            token_lp, _ = dec.per_token(latent, obs_mask, th.as_tensor(LANG.from_text(text)[None]), spatial)
        return float(token_lp[0, 4]), float(token_lp[0, 6])  # own_entity 0 move x X y Y

    right_x, right_y = coordinate_log_probs("own_entity 0 move x 9 y 5")
    assert right_x > -1e-3 and right_y > -1e-3
    wrong_x, _ = coordinate_log_probs("own_entity 0 move x 5 y 5")
    _, wrong_y = coordinate_log_probs("own_entity 0 move x 9 y 9")
    assert wrong_x < -40 and wrong_y < -40
    _, y_elsewhere = coordinate_log_probs("own_entity 0 move x 4 y 5")  # another column: no cell stands out
    assert y_elsewhere == pytest.approx(-np.log(32), abs=1e-4)


def test_policy_uses_the_spatial_head_on_relegsim_unless_told_not_to() -> None:
    env = make_vec_env("ReLeGSim-Small-Level1-v0", n_envs=1, seed=0)
    with_head = IOBCRecurrentPPO("AutoregressiveLstmPolicy", env, n_steps=8, batch_size=8, seed=0)
    assert with_head.policy.decoder.spatial is not None and with_head.policy.decoder.map_size == 32
    without = IOBCRecurrentPPO("AutoregressiveLstmPolicy", env, n_steps=8, batch_size=8, seed=0,
                               policy_kwargs={"spatial_head": False})  # fmt: skip
    assert without.policy.decoder.spatial is None


def test_entropy_matches_minus_mean_log_prob() -> None:
    """Both are unbiased estimates of the sentence entropy at one state."""
    dec = _decoder(2)
    mask = LANG.mask_from([0, 1], [2], [])
    n = 20_000
    latent = th.randn(1, 8).repeat(n, 1)
    obs_mask = th.as_tensor(mask[None].repeat(n, 0)) > 0
    with th.no_grad():
        _, lp, ent = dec.sample(latent, obs_mask)
    assert float(ent.mean()) == pytest.approx(float(-lp.mean()), rel=0.03)


def test_masked_tokens_have_zero_probability_and_padding_contributes_zero() -> None:
    dec = _decoder(3)
    mask = LANG.mask_from([0], [], [])  # no enemy detected: "attack" is masked
    obs_mask = th.as_tensor(mask[None]) > 0
    latent = th.randn(1, 8)
    attack = th.as_tensor(LANG.from_text("own_entity 0 attack enemy_entity 0")[None])
    assert float(dec.evaluate(latent, obs_mask, attack)[0].detach()) < IMPOSSIBLE_LOG_PROB
    observe = th.as_tensor(LANG.from_text("own_entity 0 observe")[None])
    token_lp, token_ent = dec.per_token(latent, obs_mask, observe)
    # "own_entity 0 observe <colon>" then the sentence is over: the remaining 12 forced paddings add exactly 0.
    assert th.all(token_lp[0, 5:] == 0) and th.all(token_ent[0, 5:] == 0)
    # Forced tokens are free too: the only living unit's index (1) and the <colon> after a stance verb (3).
    assert token_lp[0, 1] == 0 and token_lp[0, 3] == 0
    assert token_lp[0, 0] < 0 and token_lp[0, 2] < 0 and token_lp[0, 4] < 0
    probs = th.softmax(th.where(th.as_tensor(LANG.allowed_tokens(0, mask)), th.zeros(1), th.full((1,), -1e9)), -1)
    assert probs[LANG.vocab["drop"]] == 0  # no support left: drop is impossible at the start


def test_plain_multidiscrete_with_flat_mask() -> None:
    space = spaces.MultiDiscrete([3, 5, 2])
    spec = GrammarSpec.from_action_space(space)
    dec = _decoder(4, spec)
    flat = np.ones((64, 10), dtype=np.uint8)
    flat[:, 0] = 0  # position 0 may not be 0
    flat[:, 3 + 4] = 0  # position 1 may not be 4
    obs = {"action_mask": th.as_tensor(flat)}
    latent = th.randn(64, 8)
    tokens, lp, _ = dec.sample(latent, dec.observation_mask(obs))
    t = tokens.numpy()
    assert (t[:, 0] != 0).all() and (t[:, 0] < 3).all()
    assert (t[:, 1] != 4).all() and (t[:, 1] < 5).all()
    assert (t[:, 2] < 2).all()
    assert th.allclose(lp, dec.evaluate(latent, dec.observation_mask(obs), tokens)[0], atol=1e-5)


def test_ppo_update_with_zero_learning_rate_has_ratio_one() -> None:
    """Rollout log-probs (sampling, step by step) and training log-probs (teacher-forced, fused LSTM) agree."""
    env = make_vec_env("ReLeGSim-Small-Level3-v0", n_envs=2, seed=0)
    model = IOBCRecurrentPPO("AutoregressiveLstmPolicy", env, learning_rate=0.0, n_steps=32, batch_size=32, n_epochs=2,
                             iobc_beta=1.0, seed=0, policy_kwargs={"lstm_hidden_size": 32})  # fmt: skip
    model.learn(64)
    assert model.logger.name_to_value["train/approx_kl"] < 1e-6
    assert model.logger.name_to_value["train/clip_fraction"] == 0.0
    assert model.logger.name_to_value["iobc/invalid_guide_actions"] == 0


def test_predict_and_save_load_keep_everything(tmp_path) -> None:
    env = make_vec_env("ReLeGSim-Small-Level1-v0", n_envs=1, seed=0)
    model = IOBCRecurrentPPO("AutoregressiveLstmPolicy", env, n_steps=8, batch_size=8, n_epochs=1, seed=0,
                             policy_kwargs={"lstm_hidden_size": 24, "decoder_hidden_dim": 40})  # fmt: skip
    obs = env.reset()
    action, _state = model.predict(obs, deterministic=True)
    assert LANG.__class__(32, 16).is_valid(action[0], obs["token_mask"][0])
    model.policy.save(tmp_path / "policy.pt")
    policy = AutoregressiveLstmPolicy.load(tmp_path / "policy.pt")
    assert policy.lstm_actor.hidden_size == 24 and policy.decoder.gru.hidden_size == 40
    again, _ = policy.predict(obs, deterministic=True)
    assert np.array_equal(action, again)
    model.save(tmp_path / "model.zip")
    loaded = IOBCRecurrentPPO.load(tmp_path / "model.zip")
    assert np.array_equal(loaded.predict(obs, deterministic=True)[0], action)


def test_policy_works_in_plain_recurrent_ppo() -> None:
    env = make_vec_env("ReLeGSim-Small-Level2-v0", n_envs=2, seed=0)
    model = RecurrentPPO(
        AutoregressiveLstmPolicy, env, n_steps=16, batch_size=32, n_epochs=1, policy_kwargs={"lstm_hidden_size": 16}
    )
    model.learn(32)
    assert np.isfinite(model.logger.name_to_value["train/loss"])


TASK = {"n": 8, "length": 4}
TINY = {"lstm_hidden_size": 32, "net_arch": [32]}


def _exact_accuracy(model, episodes: int = 200) -> float:
    env = TokenTargetEnv(**TASK)
    hits = 0
    for ep in range(episodes):
        obs, _ = env.reset(seed=ep)
        batch = {k: v[None] for k, v in obs.items()}
        action, _ = model.predict(batch, episode_start=np.array([True]), deterministic=True)
        hits += bool(np.array_equal(action[0], env.sentence(env.target)))
    return hits / episodes


@pytest.mark.slow
def test_token_task_iobc_learns_and_reward_alone_is_slower() -> None:
    accuracy = {}
    for beta in (1.0, 0.0):
        env = make_vec_env(TokenTargetEnv, n_envs=4, seed=0, env_kwargs=TASK)
        model = IOBCRecurrentPPO("AutoregressiveLstmPolicy", env, iobc_beta=beta, n_steps=32, batch_size=64, n_epochs=4,
                                 learning_rate=3e-3, seed=0, policy_kwargs=TINY)  # fmt: skip
        model.learn(1536)
        accuracy[beta] = _exact_accuracy(model)
    assert accuracy[1.0] >= 0.95, accuracy
    assert accuracy[0.0] < accuracy[1.0], accuracy
    assert accuracy[0.0] > 0.05, accuracy  # reward alone learns something (random under the mask: (1/7)^4 < 0.001)


def test_guide_log_prob_in_one_pass_equals_evaluating_the_guide_alone() -> None:
    from sb3_contrib.common.recurrent.type_aliases import RNNStates

    env = make_vec_env("ReLeGSim-Small-Level2-v0", n_envs=4, seed=1)
    model = IOBCRecurrentPPO("AutoregressiveLstmPolicy", env, n_steps=8, batch_size=8, seed=1,
                             policy_kwargs={"lstm_hidden_size": 16})  # fmt: skip
    policy = model.policy
    obs = {k: th.as_tensor(v) for k, v in env.reset().items()}
    zeros = th.zeros(policy.lstm_actor.num_layers, 4, 16)
    states, starts = RNNStates((zeros, zeros), (zeros, zeros)), th.ones(4)
    with th.no_grad():
        actions = policy.decoder.sample(th.randn(4, policy.mlp_extractor.latent_dim_pi), policy.decoder.observation_mask(obs))[
            0
        ]
    guides = th.as_tensor(np.stack([info["guide_action"] for info in env.reset_infos]))
    actions[0] = guides[0]  # the agent said what the guide says: that row's guide log-prob is the agent's
    assert not (actions[1:] == guides[1:]).all(dim=1).any()
    rows = th.tensor([True, True, True, False])
    values, log_prob, entropy, guide_lp = policy.evaluate_actions_with_guide(obs, actions, states, starts, guides, rows)
    values2, log_prob2, entropy2 = policy.evaluate_actions(obs, actions, states, starts)
    _, guide_alone, _ = policy.evaluate_actions(obs, guides, states, starts)
    assert guide_lp is not None
    assert th.allclose(guide_lp[:3], guide_alone[:3], atol=1e-5) and float(guide_lp[3].detach()) == 0.0  # row 3: not asked
    assert th.allclose(log_prob, log_prob2, atol=1e-5)
    assert th.allclose(entropy, entropy2, atol=1e-5) and th.allclose(values, values2)
    # The shared row and the separately evaluated rows give the same gradients as evaluating the guide alone.
    grad_one = th.autograd.grad(guide_lp[:3].sum(), list(policy.decoder.parameters()), allow_unused=True)
    grad_alone = th.autograd.grad(guide_alone[:3].sum(), list(policy.decoder.parameters()), allow_unused=True)
    for a, b in zip(grad_one, grad_alone, strict=True):
        assert (a is None and b is None) or th.allclose(a, b, atol=1e-5)


# ---------------------------------------------------------------------- reference implementations (issue #19)
def _reference_per_token(dec: TokenDecoder, latent: th.Tensor, obs_mask: th.Tensor, tokens: th.Tensor, image: th.Tensor):
    """The full computation as it stood before the speed work: every position of every sentence through the GRU,
    the spatial features of every row in the default (NCHW) layout, the score map by ``einsum`` over gathered rows."""
    assert dec.spatial is not None and dec.query is not None and dec.axes is not None
    spatial = dec.spatial(image.float() * dec.spatial_scale)
    states, columns = dec.walk(tokens)
    allowed = dec._row_mask(dec._with_open_row(obs_mask), states)
    bos = th.full((tokens.shape[0], 1), dec.vocab_size, dtype=th.long)
    out = dec.gru(dec.embed(th.cat([bos, tokens[:, :-1]], dim=1)), th.tanh(dec.init(latent)).unsqueeze(0))[0]
    log_p, entropy = [], []
    for i in range(dec.length):
        score = th.einsum("bk,bkyx->byx", dec.query(out[:, i]), spatial)
        raw = dec.head(out[:, i]) + dec._coordinate_from_score(score, states[:, i], columns[:, i])
        lp = th.log_softmax(th.where(allowed[:, i], raw, th.full_like(raw, -1e9)), dim=-1)
        forced = allowed[:, i].sum(-1) <= 1
        log_p.append(th.where(forced, 0.0, lp.gather(-1, tokens[:, i : i + 1]).squeeze(-1)))
        entropy.append(th.where(forced, 0.0, -th.where(allowed[:, i], lp.exp() * lp, 0.0).sum(-1)))
    return th.stack(log_p, 1).sum(1), th.stack(entropy, 1).sum(1)


def test_compact_spatial_features_and_batched_scores_equal_the_reference() -> None:
    """Features of the coordinate rows only, read through an index, score maps by one ``bmm``, channels-last
    convolutions: log-probabilities, entropies and every gradient equal the reference computation."""
    dec = _spatial_decoder(7)
    mask = LANG.mask_from([0, 1, 2], [0, 1], ["artillery", "mines"])
    batch = 96
    obs_mask = th.as_tensor(mask[None].repeat(batch, 0)) > 0
    latent = th.randn(batch, 8)
    image = th.randint(0, 256, (batch, 3, 32, 32), dtype=th.uint8)
    obs = {dec.spatial_key: image}
    with th.no_grad():
        tokens = dec.sample(latent, obs_mask, spatial=dec.spatial_features(obs))[0]
    walked = dec.walk(tokens)
    rows = dec.coordinate_rows(walked[0])
    assert 0 < int(rows.sum()) < batch  # some sentences name a cell, some do not
    compact = dec.compact_spatial_features(obs, rows)
    assert compact is not None
    assert compact[0].shape[0] == int(rows.sum()) and (compact[1][~rows] == -1).all()
    lp, ent = dec.evaluate(latent, obs_mask, tokens, compact[0], walked, compact[1])
    lp_ref, ent_ref = _reference_per_token(dec, latent, obs_mask, tokens, image)
    assert th.allclose(lp, lp_ref, atol=1e-4) and th.allclose(ent, ent_ref, atol=1e-4)
    params = list(dec.parameters())
    grads = th.autograd.grad((lp + 0.1 * ent).sum(), params, allow_unused=True)
    grads_ref = th.autograd.grad((lp_ref + 0.1 * ent_ref).sum(), params, allow_unused=True)
    for p, a, b in zip(params, grads, grads_ref, strict=True):
        if a is None or b is None:  # the begin-of-sentence row of unused embeddings, etc.
            assert a is None or not a.any()
            continue
        assert th.allclose(a, b, atol=1e-4, rtol=1e-3), p.shape
    # A subset of the sentences read through a sub-index of the same compact features (the guide's pass).
    some = th.arange(0, batch, 3)
    lp_some = dec.log_prob(latent[some], obs_mask[some], tokens[some], compact[0], (walked[0][some], walked[1][some]),
                           compact[1][some])  # fmt: skip
    assert th.allclose(lp_some, lp_ref[some], atol=1e-4)


@pytest.mark.parametrize("size", [32, 24])
def test_spatial_encoder_equals_its_plain_sequential(size: int) -> None:
    """Channels-last convolutions and the identity pooling left out at 4x4 (32x32 maps) change nothing, gradients
    included; other sizes still pool."""
    from sb3_iobc.common.extractors import SpatialEncoder

    th.manual_seed(0)
    enc = SpatialEncoder(11)
    x = th.rand(6, 11, size, size)
    out, ref = enc(x), enc.net(x)
    assert th.allclose(out, ref, atol=1e-5)
    params = list(enc.parameters())
    for a, b in zip(th.autograd.grad(out.square().sum(), params), th.autograd.grad(ref.square().sum(), params), strict=True):
        assert th.allclose(a, b, atol=1e-4, rtol=1e-3)


@pytest.mark.skipif(not th.cuda.is_available(), reason="needs CUDA")
def test_autoregressive_policy_trains_on_cuda() -> None:
    """Nothing in the decoder, the extractor or the guide pass assumes the CPU (buffers, indices, channels-last)."""
    env = make_vec_env("ReLeGSim-Small-Level3-v0", n_envs=2, seed=0)
    model = IOBCRecurrentPPO("AutoregressiveLstmPolicy", env, n_steps=16, batch_size=16, n_epochs=1, iobc_beta=2.0,
                             device="cuda", seed=0, policy_kwargs={"lstm_hidden_size": 16, "net_arch": [16]})  # fmt: skip
    model.learn(64)
    assert next(model.policy.parameters()).is_cuda


def _reference_sample(dec: TokenDecoder, latent: th.Tensor, obs_mask: th.Tensor | None, spatial: th.Tensor | None,
                      deterministic: bool):  # fmt: skip
    """The sampler written plainly: the GRU stepped at every position with ``torch.gru_cell``, the mask applied with
    ``where``, ``torch.multinomial``, forced positions masked out of the sums; no skipping, no tables."""
    batch = latent.shape[0]
    state = th.full((batch,), dec.initial_state, dtype=th.long)
    last_x = th.zeros(batch, dtype=th.long)
    h = th.tanh(dec.init(latent))
    previous = th.full((batch,), dec.vocab_size, dtype=th.long)
    open_mask = dec._with_open_row(obs_mask)
    tokens, log_prob, entropy = [], th.zeros(batch), th.zeros(batch)
    for _ in range(dec.length):
        h = th.gru_cell(dec.embed(previous), h, dec.gru.weight_ih_l0, dec.gru.weight_hh_l0, dec.gru.bias_ih_l0,
                        dec.gru.bias_hh_l0)  # fmt: skip
        allowed = dec._row_mask(open_mask, state)
        count = allowed.sum(-1)
        raw = dec.head(h)
        if spatial is not None and dec.axes is not None:
            raw = raw + dec._coordinate_logits(h, spatial, state, last_x)
        logits = th.where(allowed, raw, th.full_like(raw, -1e9))
        log_p = th.log_softmax(logits, dim=-1)
        p = log_p.exp()
        if bool((count == 1).all()):
            tok = allowed.float().argmax(-1)  # the old sampler drew nothing where every row was forced
        else:
            tok = logits.argmax(-1) if deterministic else th.multinomial(p, 1).squeeze(1)
        forced = count <= 1
        log_prob = log_prob + th.where(forced, 0.0, log_p.gather(1, tok[:, None]).squeeze(1))
        entropy = entropy + th.where(forced, 0.0, -th.where(allowed, p * log_p, th.zeros_like(p)).sum(-1))
        tokens.append(tok)
        last_x = dec._next_x(state, tok, last_x)
        state = dec.transitions[state, tok]
        previous = tok
    return th.stack(tokens, dim=1), log_prob, entropy


@pytest.mark.parametrize("spatial_head", [False, True])
@pytest.mark.parametrize("deterministic", [False, True])
@pytest.mark.parametrize("batch", [1, 4, 64])
def test_sampler_draws_the_reference_samplers_sentences(spatial_head: bool, deterministic: bool, batch: int) -> None:
    """The fast sampler (input-gate table, skipped and settled steps, the exponential race) draws the same sentences
    from the same generator state as the plain one, with the same log-probabilities and entropies."""
    dec = _spatial_decoder(7) if spatial_head else _decoder(7)
    masks = [LANG.mask_from([0, 1, 2], [0, 1], ["mines"]), LANG.mask_from([1], [0], []), LANG.mask_from([0, 2], [], [])]
    obs_mask = th.as_tensor(np.stack([masks[i % 3] for i in range(batch)])) > 0
    latent = th.randn(batch, 8)
    spatial = th.randn(batch, 4, 32, 32) if spatial_head else None
    with th.no_grad():
        for seed in range(5):
            th.manual_seed(seed)
            tokens, lp, ent = dec.sample(latent, obs_mask, deterministic, spatial)
            th.manual_seed(seed)
            ref_tokens, ref_lp, ref_ent = _reference_sample(dec, latent, obs_mask, spatial, deterministic)
            assert th.equal(tokens, ref_tokens)
            assert th.allclose(lp, ref_lp, atol=1e-5) and th.allclose(ent, ref_ent, atol=1e-5)
            assert all(LANG.is_valid(t, m) for t, m in zip(tokens.numpy(), obs_mask.numpy().astype(np.uint8), strict=True))


@pytest.mark.parametrize("policy_name", ["AutoregressiveLstmPolicy", "MultiInputLstmPolicy"])
def test_padding_rows_are_skipped_exactly(policy_name: str) -> None:
    """``valid=`` (the buffer's mask): the encoder, the heads and the decoder run on the real steps of a padded
    minibatch only; values, log-probabilities, entropies, guide log-probabilities and the masked loss's gradients
    equal those of the computation over every row."""
    from sb3_iobc.common.extractors import TokenObsExtractor

    kwargs = {"lstm_hidden_size": 16, "net_arch": [16]}
    if policy_name == "AutoregressiveLstmPolicy":
        kwargs["decoder_hidden_dim"] = 16
    else:
        kwargs["features_extractor_class"] = TokenObsExtractor
    env = make_vec_env("ReLeGSim-Small-Level3-v0", n_envs=2, seed=0)
    model = IOBCRecurrentPPO(policy_name, env, iobc_beta=2.0, n_steps=32, batch_size=32, n_epochs=1, seed=0,
                             policy_kwargs=kwargs)  # fmt: skip
    model.learn(64)
    policy = model.policy
    padded = 0
    for data in model.rollout_buffer.get(32):
        valid = data.mask > 1e-8
        padded += int((~valid).sum())
        guided = (data.has_guide > 0) & valid
        args = (data.observations, data.actions, data.lstm_states, data.episode_starts, data.guide_actions, guided)
        results = []
        for rows in (None, valid):
            policy.optimizer.zero_grad()
            out = policy.evaluate_actions_with_guide(*args, valid=rows)
            values, log_prob, entropy, guide_lp = (x.flatten()[valid] for x in out)
            (values.sum() + log_prob.sum() + entropy.sum() + guide_lp[guided[valid]].sum()).backward()
            grads = [th.zeros_like(p) if p.grad is None else p.grad.clone() for p in policy.parameters()]
            results.append(([values, log_prob, entropy, guide_lp], grads))
        (full, full_grads), (compact, compact_grads) = results
        for a, b in zip(full, compact, strict=True):
            assert th.allclose(a, b, atol=1e-5)
        for a, b in zip(full_grads, compact_grads, strict=True):
            assert th.allclose(a, b, atol=1e-4, rtol=1e-4)
    assert padded > 0  # the minibatches had padding to skip


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, 16), min_size=1, max_size=200), st.integers(0, 64))
def test_length_groups_cover_each_sentence_once_at_its_length(lengths: list[int], step_cost: int) -> None:
    """The teacher-forced GRU's groups: every sentence with a free position in exactly one group whose steps reach
    its length, none of the others; and no grouping is cheaper (brute force over the cut points)."""
    from itertools import combinations

    from sb3_iobc.common.tokens import _length_groups

    tensor = th.tensor(lengths)
    groups = _length_groups(tensor, step_cost)
    seen = th.cat([rows for rows, _ in groups]) if groups else th.zeros(0, dtype=th.long)
    assert sorted(seen.tolist()) == [i for i, n in enumerate(lengths) if n > 0]
    for rows, steps in groups:
        assert int(tensor[rows].max()) == steps

    def cost(cuts: tuple[int, ...], present: list[int]) -> int:
        total, low = 0, 0
        for high in (*cuts, present[-1]):
            n = sum(low < x <= high for x in lengths)
            total += (n + step_cost) * high if n else 0
            low = high
        return total

    present = sorted({n for n in lengths if n > 0})
    if present:
        best = min(cost(c, present) for k in range(len(present)) for c in combinations(present[:-1], k))
        assert sum((len(rows) + step_cost) * steps for rows, steps in groups) == best
