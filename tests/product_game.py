"""A tiny cooperative PettingZoo ParallelEnv for training tests: the product game.

N agents, one continuous action each in [-1, 1], a constant observation
``o^i = (1,)``, and the shared reward ``r = prod_i a^i`` at every step.  An
episode lasts ``horizon`` steps and ends by truncation (a time limit), or by
termination when ``horizon == 1`` (a one-shot game).  The optimum is every
agent at the same corner sign pattern with an even number of -1 (r = 1); a
uniform random policy has E[r] = prod_i E[a^i] = 0 and, for N = 2,
Var[r] = E[a^2]^2 = 1/9.  An untrained tanh-Gaussian policy with a small
mean also earns about 0, so a high return needs learned coordination.

``bad_reward_at=k`` makes the k-th step taken by this instance (counted over
its lifetime, from 1) return ``bad_reward`` (NaN by default) for agent
``bad_agent``, to test the training loop's stop on non-finite values.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv


class ProductGame(ParallelEnv):
    """Reward ``prod_i a^i`` for ``horizon`` steps; see the module docstring."""

    def __init__(
        self,
        n_agents: int = 2,
        horizon: int = 1,
        bad_reward_at: int | None = None,
        bad_agent: int = 1,
        bad_reward: float = float("nan"),
    ):
        self.metadata = {"name": "product_game_v0", "render_modes": []}
        self.possible_agents = [f"agent_{i}" for i in range(n_agents)]
        self.agents: list[str] = []
        self.horizon = horizon
        self.max_cycles = horizon
        self.bad_reward_at, self.bad_agent, self.bad_reward = bad_reward_at, bad_agent, bad_reward
        self.steps_taken = 0
        self._t = 0

    def observation_space(self, agent):
        return spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float64)

    def action_space(self, agent):
        return spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float64)

    def _obs(self) -> dict:
        return {a: np.ones(1) for a in self.possible_agents}

    def reset(self, seed=None, options=None):
        self.agents = list(self.possible_agents)
        self._t = 0
        return self._obs(), {a: {} for a in self.agents}

    def step(self, actions):
        self._t += 1
        self.steps_taken += 1
        r = float(np.prod([actions[a][0] for a in self.possible_agents]))
        rewards = {a: r for a in self.possible_agents}
        if self.steps_taken == self.bad_reward_at:
            rewards[self.possible_agents[self.bad_agent]] = self.bad_reward
        end = self._t >= self.horizon
        terms = {a: end and self.horizon == 1 for a in self.possible_agents}
        truncs = {a: end and self.horizon > 1 for a in self.possible_agents}
        if end:
            self.agents = []
        return self._obs(), rewards, terms, truncs, {a: {} for a in self.possible_agents}


def parallel_env(**kwargs) -> ProductGame:
    """Factory for ``make_parallel_env("tests.product_game:parallel_env")``."""
    return ProductGame(**kwargs)


def nan_reward_game(**kwargs) -> ProductGame:
    """A 3-step product game whose 8th step gives agent_1 a NaN reward (CLI failure tests)."""
    return ProductGame(**{"horizon": 3, "bad_reward_at": 8, "bad_agent": 1, **kwargs})
