"""Per-token negative log-likelihood of the guides' sentences under a trained model, on guide-driven episodes.

    python experiments/bc_diagnosis.py logs/iobc_ppo_lstm/ReLeGSim-Small-v0_1/ReLeGSim-Small-v0.zip [--levels 1 2 3] \
        [--guide rule_agents:MoveToCenterAgent]

Shows where behavior cloning fails: for each guided level, the share of empty guide sentences and the mean NLL of
each sentence position (the model's LSTM state is carried along the episode, the guide's actions are executed).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch as th
from sb3_contrib.common.recurrent.type_aliases import RNNStates

from relegsim_env.env import ReLeGSimEnv
from sb3_iobc import IOBCRecurrentPPO


def diagnose(path: str, levels: tuple[int, ...] = (1, 2, 3), episodes: int = 6, guide: str | None = None) -> None:
    model = IOBCRecurrentPPO.load(path, device="cpu")
    policy = model.policy
    size = int(model.observation_space["image"].shape[-1])
    hidden = (policy.lstm_actor.num_layers, 1, policy.lstm_actor.hidden_size)
    for level in levels:
        env = ReLeGSimEnv(level=level, map_size=size, guides={level: guide} if guide else None)
        nll, empty, firsts = [], 0, []
        for ep in range(episodes):
            obs, info = env.reset(seed=ep)
            state = (np.zeros(hidden), np.zeros(hidden))
            start, done = np.array([True]), False
            while not done and "guide_action" in info:
                guide = info["guide_action"]
                batch = {k: th.as_tensor(v[None]) for k, v in obs.items()}
                lstm = (th.as_tensor(state[0], dtype=th.float32), th.as_tensor(state[1], dtype=th.float32))
                with th.no_grad():
                    latent, _, _, _ = policy._core(batch, RNNStates(lstm, lstm), th.as_tensor(start, dtype=th.float32))
                    mask = policy.decoder.observation_mask(batch)
                    spatial = policy.decoder.spatial_features(batch)
                    log_p, _ = policy.decoder.per_token(latent, mask, th.as_tensor(guide[None]), spatial)
                nll.append(-log_p[0].numpy())
                empty += int(guide[0] == env.language.vocab.colon)
                firsts.append(int(guide[0]))
                _, state = model.predict({k: v[None] for k, v in obs.items()}, state=state, episode_start=start)
                start = np.array([False])
                obs, _, term, trunc, info = env.step(guide)
                done = term or trunc
        table = np.array(nll)
        print(f"level {level}: {len(table)} guided steps, {empty / len(table):.0%} empty guide sentences, "
              f"mean sentence NLL {table.sum(1).mean():.2f}")  # fmt: skip
        print("  NLL per position:", np.round(table.mean(0), 2).tolist())
        speaking = table[np.array(firsts) != env.language.vocab.colon]
        if len(speaking):
            print(f"  NLL per position, the {len(speaking)} non-empty guide sentences only:",
                  np.round(speaking.mean(0), 2).tolist())  # fmt: skip


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("model")
    parser.add_argument("--levels", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--guide", default=None, help="entry point of the guide to score (default: each level's own)")
    args = parser.parse_args()
    diagnose(args.model, tuple(args.levels), guide=args.guide)
