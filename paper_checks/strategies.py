"""Shared Hypothesis strategies: random finite Markov games with a policy, q and an objective.

The ranges are those of derivations Sec. 3.3, narrowed so that a drawn example is
never degenerate (issue 12): ``S`` in [1, 4], ``N`` in [2, 3], action counts
in [2, 3], ``|Z|`` in [1, 3], ``gamma`` in [0.3, 0.99], ``beta`` in [0.05, 3]
with a regulariser present (``entropy="none"`` is never drawn together with
``mi_coef="none"``), Dirichlet transitions with concentration down to 0.3
(peaky), rewards ``N(0, 1) * scale``, shared or per-agent, random policies
and ``q`` with a floor of 1e-6.  With gamma = 0 the contraction assertions
read 0 <= 0, without a regulariser the Lemma 1 checks cannot see h, and a
single-action agent has nothing to improve; those corners are kept as
explicit examples (:data:`DEGENERATE_CORNERS`, :func:`with_degenerate_corners`)
so they are still run, every time, next to the random draws.
Hypothesis draws the sizes, conventions and a seed; the arrays come from
``numpy.random.default_rng(seed)``, so a failing example shrinks on sizes and
reproduces bitwise from its seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from hypothesis import example
from hypothesis import strategies as st

from tabular.evaluation import ENTROPY_MODES, MI_COEFS, Objective
from tabular.games import MarkovGame, random_game
from tabular.information import VariationalQ, random_q
from tabular.policies import LatentPolicy, random_policy

# Full support for the random policies and q (derivations 3.3): keeps log q bounded (E6).
PROBABILITY_FLOOR = 1e-6
MAX_GAMMA = 0.99
MAX_BETA = 3.0
# Non-degenerate draws (issue 12): gamma = 0 makes T^pi Q constant in Q (contraction
# checks 0 <= 0); beta = 0 or no regulariser hides h; one action leaves nothing to improve.
MIN_GAMMA = 0.3
MIN_BETA = 0.05
MIN_ACTIONS = 2
MIN_CONCENTRATION = 0.3
MAX_CONCENTRATION = 3.0
MAX_REWARD_SCALE = 10.0


@dataclass(frozen=True, eq=False)
class Instance:
    """One random instance: a game, a joint policy, variational tables and an objective."""

    game: MarkovGame
    policy: LatentPolicy
    q: VariationalQ
    objective: Objective
    seed: int

    @property
    def rng(self) -> np.random.Generator:
        """A fresh generator for test-side draws (seeded apart from the instance's own)."""
        return np.random.default_rng([self.seed, 1])


def build_instance(
    seed: int,
    n_states: int,
    n_actions: tuple[int, ...],
    n_latents: int,
    gamma: float,
    beta: float,
    entropy: str = "marginal",
    mi_coef: str = "paper",
    concentration: float = 1.0,
    reward_scale: float = 1.0,
    shared_reward: bool = True,
) -> Instance:
    """The instance of these parameters (what :func:`instances` draws; also for ``@example``)."""
    rng = np.random.default_rng(seed)
    game = random_game(rng, n_states, n_actions, gamma, concentration, reward_scale, shared_reward)
    policy = random_policy(rng, n_states, n_actions, n_latents, concentration, PROBABILITY_FLOOR)
    q = random_q(rng, n_states, n_actions, concentration, PROBABILITY_FLOOR)
    return Instance(game, policy, q, Objective(beta, entropy, mi_coef), seed)


@st.composite
def instances(
    draw,
    max_states: int = 4,
    n_agents: tuple[int, int] = (2, 3),
    max_actions: int = 3,
    max_latents: int = 3,
    entropies: tuple[str, ...] = ENTROPY_MODES,
    mi_coefs: tuple[str, ...] = MI_COEFS,
    min_beta: float = MIN_BETA,
    shared_reward: bool | None = None,
    min_latents: int = 1,
    min_gamma: float = MIN_GAMMA,
) -> Instance:
    """Draw a non-degenerate :class:`Instance` (module docstring), narrowed by the arguments.

    ``entropy="none"`` is drawn only with a ``mi_coef`` other than ``"none"``
    (when ``mi_coefs`` offers one), so the regulariser ``h`` is never
    identically zero.
    """
    n_s = draw(st.integers(1, max_states))
    n = draw(st.integers(*n_agents))
    n_actions = tuple(draw(st.lists(st.integers(MIN_ACTIONS, max_actions), min_size=n, max_size=n)))
    entropy = draw(st.sampled_from(entropies))
    with_h = tuple(m for m in mi_coefs if m != "none") if entropy == "none" else mi_coefs
    return build_instance(
        seed=draw(st.integers(0, 2**32 - 1)),
        n_states=n_s,
        n_actions=n_actions,
        n_latents=draw(st.integers(min_latents, max_latents)),
        gamma=draw(st.floats(min_gamma, MAX_GAMMA)),
        beta=draw(st.floats(min_beta, MAX_BETA)),
        entropy=entropy,
        mi_coef=draw(st.sampled_from(with_h or mi_coefs)),
        concentration=draw(st.floats(MIN_CONCENTRATION, MAX_CONCENTRATION)),
        reward_scale=draw(st.floats(0.1, MAX_REWARD_SCALE)),
        shared_reward=draw(st.booleans()) if shared_reward is None else shared_reward,
    )


# The corners the random draws exclude, run as explicit examples of the general checks.
DEGENERATE_CORNERS = {
    "gamma_zero": build_instance(101, 3, (2, 3), 2, 0.0, 1.0),
    "single_action_agent": build_instance(102, 2, (1, 3), 2, 0.9, 1.0),
    "beta_zero": build_instance(103, 2, (2, 3), 2, 0.9, 0.0),
    "no_regulariser": build_instance(104, 2, (2, 2, 2), 2, 0.8, 1.0, "none", "none"),
    "one_state_one_latent": build_instance(105, 1, (2, 2), 1, 0.5, 1.0, "conditional", "bound"),
}


def with_degenerate_corners(*extra):
    """``@example(corner, *extra)`` for every instance of :data:`DEGENERATE_CORNERS`."""

    def decorate(test):
        for corner in DEGENERATE_CORNERS.values():
            test = example(corner, *extra)(test)
        return test

    return decorate


def q_scale(q_values: np.ndarray) -> float:
    """The scale ``1 + ||Q||_inf`` that relative tolerances multiply (derivations 3.3)."""
    return 1.0 + float(np.max(np.abs(q_values)))
