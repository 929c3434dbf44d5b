"""The random valid policy: the baseline every guide and learner is compared with."""

from __future__ import annotations

import numpy as np

from relegsim_env.core.sim import Command, Simulation
from relegsim_env.language import Language
from rule_agents.base import RuleAgent


class RandomValidAgent(RuleAgent):
    """Draws each token uniformly among those the grammar and the current masks allow.

    :param language: the env's language
    :param seed: seed of its own generator
    """

    def __init__(self, language: Language, seed: int | None = None) -> None:
        super().__init__(language)
        self.rng = np.random.default_rng(seed)

    def commands(self, sim: Simulation) -> list[Command]:
        return self.language.parse(self.act(sim), self.language.token_mask(sim))[0]

    def act(self, sim: Simulation) -> np.ndarray:
        return self.language.sample(self.rng, self.language.token_mask(sim))
