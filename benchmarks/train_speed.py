"""Training env-steps/s: IOBCRecurrentPPO vs stock RecurrentPPO (same env, policy, hyperparameters, process).

    python -m benchmarks.train_speed [--steps 4096] [--repeats 2]

Rows (each an A/B pair measured alternately, best of ``--repeats``; ``--rows`` picks some):

* ``mlp_lstm_len{16,64,128,256}``: stock ``RecurrentPPO("MlpLstmPolicy")`` vs
  ``IOBCRecurrentPPO("MlpLstmPolicy", iobc_beta=0)`` with RecurrentPPO's default hyperparameters (n_steps 128,
  batch 128, 10 epochs), 8 envs, on a cheap env whose episodes last 16 to 256 steps (ReLeGSim's levels run 80 to
  several hundred). The sb3-contrib time loop runs over the padded sequence length whenever a minibatch holds an
  episode start, so its cost grows with the episode length; ours is one fused LSTM call;
* ``relegsim_multiinput``: the same on ReLeGSim-Small-Level3 with ``MultiInputLstmPolicy`` (our CNN extractor),
  where the env and the CNN take most of the time;
* ``iobc_overhead``: ``AutoregressiveLstmPolicy`` (with and without its spatial head) on ReLeGSim-Small-Level3 at
  β = 2 vs β = 0, end to end; ``iobc_train_overhead``: ``train()`` alone on the same filled buffer;
* ``token_head``: the autoregressive decoder vs the flat multi-discrete head (both IOBC, β = 0), and the decoder's
  share of a ``train()`` call's time;
* ``spatial_head``: the autoregressive policy with its spatial coordinate head vs without (both IOBC, β = 2);
* buffer memory of image observations, ours vs stock;
* ``ar_vs_flat`` (issue #19): ``AutoregressiveLstmPolicy`` as shipped (spatial head on) vs the flat multi-discrete
  head (``MultiInputLstmPolicy`` + ``TokenObsExtractor``), both ``IOBCRecurrentPPO`` at β = 2, CPU config, 4 envs;
* ``stock_vs_default``: stock ``RecurrentPPO("MultiInputLstmPolicy")`` with ``TokenObsExtractor`` (flat head) vs
  ``IOBCRecurrentPPO("AutoregressiveLstmPolicy")``, β = 2, same env, envs and hyperparameters;
* ``scaling``: the autoregressive policy at 4, 16 and 64 envs (n_steps 64, 16, 4: the same 256-step rollout);
* ``decoder_hidden``: the autoregressive policy with the decoder's GRU at 128 units (the default and the CPU
  config's) vs 64, β = 2 (64 units train faster but clone the guide slower: docs/benchmarks.md).

The autoregressive policy is the CPU config's (``zoo_configs/iobc_ppo_lstm.yml``, ``ReLeGSim-Small-v0``:
``policy_kwargs`` as shipped) in every row.

The last three rows also report ``cpu_*`` rates (process CPU time instead of wall time: steadier on a shared
machine) and, per side, where the time goes: in ``collect_rollouts`` the policy's forward vs the env's step, in
``train()`` the features extractor, the decoder's teacher-forced passes, ``backward`` and the rest (LSTMs, heads,
optimizer), as seconds over the timed steps.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import torch as th

SMALL_MLP: dict[str, Any] = {"lstm_hidden_size": 64, "net_arch": [64]}
ROWS = ("mlp_lstm", "relegsim_multiinput", "iobc_overhead", "iobc_train_overhead", "token_head", "spatial_head",
        "decoder_share", "buffer_bytes", "ar_vs_flat", "stock_vs_default", "scaling", "decoder_hidden")  # fmt: skip


def _steps_per_second(make: Any, steps: int) -> float:
    model = make()
    model.learn(model.n_steps * model.n_envs)  # warm-up: one rollout and one update
    t = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - t)


def _pair(make_a: Any, make_b: Any, steps: int, repeats: int) -> dict[str, float]:
    """Best of ``repeats`` for A and for B, measured alternately (A B A B ...) so a load change hits both."""
    a_rates, b_rates = [], []
    for _ in range(repeats):
        a_rates.append(_steps_per_second(make_a, steps))
        b_rates.append(_steps_per_second(make_b, steps))
    a, b = max(a_rates), max(b_rates)
    return {"a_steps_per_s": a, "b_steps_per_s": b, "b_over_a": b / a}


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=4096)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--episode-lengths", type=int, nargs="+", default=[16, 64, 128, 256])
    parser.add_argument("--rows", nargs="+", default=list(ROWS), choices=ROWS)
    args = parser.parse_args(argv)
    th.set_num_threads(1)

    from sb3_contrib import RecurrentPPO
    from stable_baselines3.common.env_util import make_vec_env

    import relegsim_env  # noqa: F401
    from sb3_iobc import IOBCRecurrentPPO
    from sb3_iobc.common.extractors import TokenObsExtractor
    from tests.toy_envs import GuidedIdentityEnv

    # RecurrentPPO's own defaults (n_steps 128, batch_size 128, n_epochs 10): nothing tuned for either side.
    ppo: dict[str, Any] = {"seed": 0, "verbose": 0}
    out: dict[str, Any] = {}

    def toy(length: int) -> Any:
        return make_vec_env(GuidedIdentityEnv, n_envs=8, seed=0, env_kwargs={"episode_length": length})

    for length in args.episode_lengths if "mlp_lstm" in args.rows else ():
        out[f"mlp_lstm_len{length}"] = _pair(
            lambda n=length: RecurrentPPO("MlpLstmPolicy", toy(n), policy_kwargs=SMALL_MLP, **ppo),
            lambda n=length: IOBCRecurrentPPO("MlpLstmPolicy", toy(n), iobc_beta=0.0, policy_kwargs=SMALL_MLP, **ppo),
            args.steps, args.repeats,
        )  # fmt: skip

    def level3() -> Any:
        return make_vec_env("ReLeGSim-Small-Level3-v0", n_envs=4, seed=0)

    multi: dict[str, Any] = {"features_extractor_class": TokenObsExtractor, **SMALL_MLP}
    if "relegsim_multiinput" in args.rows:
        out["relegsim_multiinput"] = _pair(
            lambda: RecurrentPPO("MultiInputLstmPolicy", level3(), policy_kwargs=multi, **ppo),
            lambda: IOBCRecurrentPPO("MultiInputLstmPolicy", level3(), iobc_beta=0.0, policy_kwargs=multi, **ppo),
            args.steps, args.repeats,
        )  # fmt: skip
    # The project's CPU configuration (zoo_configs/*.yml: n_steps 64, batch 128, 4 epochs) for the remaining rows.
    small: dict[str, Any] = {**ppo, "n_steps": 64, "batch_size": 128, "n_epochs": 4}
    for spatial in (True, False) if "iobc_overhead" in args.rows else ():
        out[f"iobc_overhead_spatial_head_{spatial}"] = _pair(
            _autoregressive(level3, small, 0.0, spatial), _autoregressive(level3, small, 2.0, spatial),
            args.steps, args.repeats,
        )  # fmt: skip
    for spatial in (True, False) if "iobc_train_overhead" in args.rows else ():
        out[f"iobc_train_overhead_spatial_head_{spatial}"] = _train_overhead(level3, small, spatial)
    if "token_head" in args.rows:
        out["token_head"] = _pair(
            lambda: IOBCRecurrentPPO("MultiInputLstmPolicy", level3(), iobc_beta=0.0, policy_kwargs=multi, **small),
            _autoregressive(level3, small, 0.0),
            args.steps, args.repeats,
        )  # fmt: skip
    if "spatial_head" in args.rows:
        out["spatial_head"] = _pair(
            _autoregressive(level3, small, 2.0, False), _autoregressive(level3, small, 2.0, True), args.steps, args.repeats
        )
    if "decoder_share" in args.rows:
        out["decoder_forward_share_of_train"] = _decoder_share(level3, small)
    if "buffer_bytes" in args.rows:
        out["buffer_bytes"] = _buffer_bytes(level3, multi, small)
    iobc_flat = {**small, "iobc_beta": 2.0}
    if "ar_vs_flat" in args.rows:
        out["ar_vs_flat"] = _profiled_pair(
            lambda: IOBCRecurrentPPO("MultiInputLstmPolicy", level3(), policy_kwargs=multi, **iobc_flat),
            _autoregressive(level3, small, 2.0),
            args.steps, args.repeats,
        )  # fmt: skip
    if "stock_vs_default" in args.rows:
        out["stock_vs_default"] = _profiled_pair(
            lambda: RecurrentPPO("MultiInputLstmPolicy", level3(), policy_kwargs=multi, **small),
            _autoregressive(level3, small, 2.0),
            args.steps, args.repeats,
        )  # fmt: skip
    for n_envs in (4, 16, 64) if "scaling" in args.rows else ():
        scaled = {**small, "n_steps": 256 // n_envs}
        vec = lambda n=n_envs: make_vec_env("ReLeGSim-Small-Level3-v0", n_envs=n, seed=0)  # noqa: E731
        out[f"scaling_{n_envs}_envs"] = _profiled(_autoregressive(vec, scaled, 2.0), max(args.steps, 4 * 256), args.repeats)
    if "decoder_hidden" in args.rows:
        out["decoder_hidden"] = _profiled_pair(
            _autoregressive(level3, small, 2.0), _autoregressive(level3, small, 2.0, decoder_hidden_dim=64),
            args.steps, args.repeats,
        )  # fmt: skip
    print(json.dumps(out, indent=1, default=lambda x: round(x, 3) if isinstance(x, float) else str(x)))
    return out


def _profiled(make: Any, steps: int, repeats: int) -> dict[str, Any]:
    """Best of ``repeats`` of :func:`_timed_run` (by wall time), with its profile."""
    runs = [_timed_run(make, steps) for _ in range(repeats)]
    return max(runs, key=lambda r: r["steps_per_s"])


def _profiled_pair(make_a: Any, make_b: Any, steps: int, repeats: int) -> dict[str, Any]:
    """:func:`_pair` with the profile of each side and ratios of wall and of process CPU time (A B A B ...)."""
    a_runs, b_runs = [], []
    for _ in range(repeats):
        a_runs.append(_timed_run(make_a, steps))
        b_runs.append(_timed_run(make_b, steps))
    a = max(a_runs, key=lambda r: r["steps_per_s"])
    b = max(b_runs, key=lambda r: r["steps_per_s"])
    cpu_a, cpu_b = max(r["cpu_steps_per_s"] for r in a_runs), max(r["cpu_steps_per_s"] for r in b_runs)
    return {"b_over_a": b["steps_per_s"] / a["steps_per_s"], "cpu_b_over_a": cpu_b / cpu_a, "a": a, "b": b}


def _timed_run(make: Any, steps: int) -> dict[str, Any]:
    """env-steps/s (wall and process CPU time) of ``learn(steps)`` after a warm-up, and where the time went.

    Timers wrap ``policy.forward`` and ``env.step`` (rollouts), ``train``, the features extractor, the token
    decoder's ``per_token`` (the autoregressive policy only) and ``Tensor.backward``, for the timed steps only.
    """
    model = make()
    model.learn(model.n_steps * model.n_envs)  # warm-up: one rollout and one update
    spent: dict[str, float] = {}

    def timer(name: str, fn: Any) -> Any:
        def timed(*a: Any, **kw: Any) -> Any:
            t = time.perf_counter()
            try:
                return fn(*a, **kw)
            finally:
                spent[name] = spent.get(name, 0.0) + time.perf_counter() - t

        return timed

    policy = model.policy
    policy.forward = timer("rollout_policy_forward", policy.forward)
    model.env.step = timer("rollout_env_step", model.env.step)
    model.train = timer("train", model.train)
    extractor = policy.features_extractor
    extractor.forward = timer("train_and_rollout_extractor", extractor.forward)
    decoder = getattr(policy, "action_net", None)
    if decoder is not None and hasattr(decoder, "per_token"):
        decoder.per_token = timer("train_decoder_per_token", decoder.per_token)
    backward = th.Tensor.backward
    th.Tensor.backward = timer("train_backward", backward)  # type: ignore[method-assign]
    try:
        t, cpu = time.perf_counter(), time.process_time()
        model.learn(steps, reset_num_timesteps=False)
        wall, cpu = time.perf_counter() - t, time.process_time() - cpu
    finally:
        th.Tensor.backward = backward  # type: ignore[method-assign]
    return {"steps_per_s": steps / wall, "cpu_steps_per_s": steps / cpu, "wall_s": wall,
            **{k: round(v, 3) for k, v in sorted(spent.items())}}  # fmt: skip


def shipped_policy_kwargs() -> dict[str, Any]:
    """The CPU config's ``policy_kwargs`` (``iobc_ppo_lstm.yml``, ``ReLeGSim-Small-v0``), as a user gets them."""
    from sb3_iobc.app.zoo import default_config_file, load_config

    return dict(load_config(default_config_file("iobc_ppo_lstm"), "ReLeGSim-Small-v0", "iobc_ppo_lstm")["policy_kwargs"])


def _autoregressive(level3: Any, small: dict[str, Any], beta: float, spatial_head: bool = True, **policy: Any) -> Any:
    """A factory of IOBC models with ``AutoregressiveLstmPolicy`` on level 3 (the CPU configuration)."""
    from sb3_iobc import IOBCRecurrentPPO

    policy_kwargs = {**shipped_policy_kwargs(), "spatial_head": spatial_head, **policy}
    return lambda: IOBCRecurrentPPO("AutoregressiveLstmPolicy", level3(), iobc_beta=beta, policy_kwargs=policy_kwargs, **small)


def _train_overhead(level3: Any, small: dict[str, Any], spatial: bool) -> dict[str, float]:
    """``train()`` alone at β = 0 and β = 2 on the same filled buffer and the same starting weights (best of 3)."""
    import copy

    model: Any = _autoregressive(level3, small, 2.0, spatial)()
    model.learn(1024)  # a filled buffer from a policy that has trained a little
    params = copy.deepcopy(model.policy.state_dict())
    optimizer = copy.deepcopy(model.policy.optimizer.state_dict())
    times: dict[float, list[float]] = {0.0: [], 2.0: []}
    for _ in range(3):
        for beta in times:
            model.policy.load_state_dict(params)
            model.policy.optimizer.load_state_dict(optimizer)
            model.iobc_beta = beta
            t = time.perf_counter()
            model.train()
            times[beta].append(time.perf_counter() - t)
    best0, best2 = min(times[0.0]), min(times[2.0])
    return {"train_s_beta0": best0, "train_s_beta2": best2, "cost": best2 / best0 - 1.0}


def _decoder_share(level3: Any, small: dict[str, Any]) -> float:
    # The decoder's share of one train() call (forward passes of the teacher-forced decoder; backward not split).
    model: Any = _autoregressive(level3, small, 2.0)()
    model.learn(model.n_steps * model.n_envs)
    decoder = model.policy.decoder
    spent = [0.0]
    original = decoder.evaluate

    def timed(*a: Any, **kw: Any) -> Any:
        t = time.perf_counter()
        result = original(*a, **kw)
        spent[0] += time.perf_counter() - t
        return result

    decoder.evaluate = timed
    t = time.perf_counter()
    model.train()
    total = time.perf_counter() - t
    return spent[0] / total


def _buffer_bytes(level3: Any, multi: dict[str, Any], small: dict[str, Any]) -> dict[str, Any]:
    from sb3_contrib import RecurrentPPO

    from sb3_iobc import IOBCRecurrentPPO

    stock: Any = RecurrentPPO("MultiInputLstmPolicy", level3(), policy_kwargs=multi, **small)
    ours: Any = IOBCRecurrentPPO("MultiInputLstmPolicy", level3(), policy_kwargs=multi, **small)
    mem_stock = sum(v.nbytes for v in stock.rollout_buffer.observations.values())
    mem_ours = sum(v.nbytes for v in ours.rollout_buffer.observations.values())
    mem_ours += ours.rollout_buffer.guide_actions.nbytes + ours.rollout_buffer.has_guide.nbytes
    return {"stock": mem_stock, "ours_incl_guides": mem_ours, "ours_over_stock": mem_ours / mem_stock,
            "image_dtype_stock": str(stock.rollout_buffer.observations["image"].dtype)}  # fmt: skip


if __name__ == "__main__":
    main()
