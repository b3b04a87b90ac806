"""PettingZoo ParallelEnv plumbing shared by the two particle environments.

Cooperative navigation and predator-prey differ only in what they spawn, how
they score a step and what each agent sees; the world (N movable agents and
K fixed entities: landmarks or preys), the physics step, the dictionaries of
the PettingZoo API, the time limit, seeding and action checking live here
once.  A subclass implements ``_spawn``, ``_score``, ``_observation_index``
and ``state``, all on arrays with agents as the first axis.

The world is a :class:`~vm3ac_ref.envs.physics.ParticleWorld` stepped in
place: after every change of the positions it measures the geometry of
[fixed entities, agents] seen from every agent once; the reward and the
observation of that step and the contact forces of the next step all read it.
An observation is one gather from the world's buffer, whose index the
subclass obtains by applying its observation function to the buffer's own
positions (the function only rearranges entries, so the gather returns what
the function would, D-160).

Conventions (documented in docs/decisions.md and docs/engineering.md):

- Actions are 2-D forces in [-1, 1]^2; out-of-range entries are clipped,
  NaN/inf raise ``ValueError`` (D-41).
- ``reset(seed=s)`` makes a fresh ``numpy.random.default_rng(s)``;
  ``reset()`` without a seed continues the current generator, so a run of
  episodes after one seeded reset is reproducible (D-59).
- The only episode end is the time limit ``max_cycles`` (the paper's T); it is
  reported as a truncation for every agent, never as a termination (D-52).
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from vm3ac_ref._checks import check_float_array
from vm3ac_ref.envs.physics import ParticlePhysics, ParticleWorld, check_actions

#: Dimension of the physical action (a 2-D force) of every particle agent.
FORCE_DIM = 2


class ParticleParallelEnv(ParallelEnv, ABC):
    """Base class: N homogeneous agents with 2-D force actions and a time limit.

    Parameters
    ----------
    agent_names : list of str
        ``possible_agents``, in the fixed order of the agent axis.
    obs_dim : int
        O, length of every agent's observation.
    state_dim : int
        Length of the global state returned by ``state()``.
    max_cycles : int
        T, the number of steps after which every agent is truncated.
    sizes : ndarray, shape (N,)
        Agent radii for the contacts.
    collide : ndarray of bool, shape (N,)
        Which agents take part in contacts.
    fixed : ndarray, shape (K, 2)
        Initial positions of the K fixed entities (landmarks, preys).
    physics : ParticlePhysics
    render_mode : None
        Rendering is not implemented; anything but None is refused.
    n_extra : int
        E, values of the subclass's own kept in the world buffer (``self._world.extra``).

    Attributes ``_pos``, ``_vel`` (N, 2) and ``_fixed`` (K, 2) are views of the
    world buffer: they always show the current world.
    """

    def __init__(
        self,
        agent_names: list[str],
        obs_dim: int,
        state_dim: int,
        max_cycles: int,
        sizes: np.ndarray,
        collide: np.ndarray,
        fixed: np.ndarray,
        physics: ParticlePhysics,
        render_mode: str | None = None,
        n_extra: int = 0,
    ) -> None:
        if not (isinstance(max_cycles, int | np.integer) and max_cycles >= 1):
            raise ValueError(f"max_cycles: expected an integer >= 1, got {max_cycles!r}")
        if render_mode is not None:
            raise ValueError(f"render_mode: expected None (no rendering), got {render_mode!r}")
        self.render_mode = None
        self.possible_agents = list(agent_names)
        self.agents: list[str] = []
        self.max_cycles = int(max_cycles)
        self.physics = physics
        self._obs_spaces = {
            a: spaces.Box(-np.inf, np.inf, (obs_dim,), np.float64) for a in self.possible_agents
        }
        self._act_spaces = {
            a: spaces.Box(-1.0, 1.0, (FORCE_DIM,), np.float64) for a in self.possible_agents
        }
        self.state_space = spaces.Box(-np.inf, np.inf, (state_dim,), np.float64)
        self._rng = np.random.default_rng()  # D-59: replaced by reset(seed=...)
        self._t = 0
        self._n = len(self.possible_agents)
        self._world = ParticleWorld(sizes, collide, len(fixed), physics, n_extra)
        self._pos, self._vel, self._fixed = self._world.pos, self._world.vel, self._world.fixed
        index = self._observation_index(self._world.layout())  # (N, O), positions in the buffer
        self._obs_index = index.astype(np.intp)  # (N, O)
        zeros = np.zeros((self._n, 2))  # (N, 2)
        self._set_world(zeros, zeros, fixed)

    def _set_world(self, pos: np.ndarray, vel: np.ndarray, fixed: np.ndarray) -> None:
        """Place agents (positions, velocities (N, 2)) and fixed entities (K, 2); measure."""
        expected = {"pos": (self._n, 2), "vel": (self._n, 2), "fixed": self._fixed.shape}
        for name, x in (("pos", pos), ("vel", vel), ("fixed", fixed)):
            check_float_array(x, name, ndim=2)
            if x.shape != expected[name]:
                raise ValueError(f"{name}: expected shape {expected[name]}, got {x.shape}")
        self._world.place(pos, vel, fixed)

    def observation_space(self, agent: str) -> spaces.Box:
        """Box(-inf, inf, (O,)), the same object on every call."""
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        """Box(-1, 1, (2,)): the 2-D force, the same object on every call."""
        return self._act_spaces[agent]

    def reset(
        self, seed: int | None = None, options: dict | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        """Start an episode; a seed replaces the generator, None continues it (D-59)."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._spawn(self._rng)
        self._t = 0
        self.agents = self.possible_agents[:]
        obs = self._observations()  # (N, O)
        return dict(zip(self.agents, obs, strict=True)), {a: {} for a in self.agents}

    def step(self, actions: dict[str, np.ndarray]) -> tuple[dict, dict, dict, dict, dict]:
        """Apply one force per live agent; return the five PettingZoo dictionaries.

        Raises
        ------
        RuntimeError
            When called after the episode ended, before ``reset``.
        ValueError
            On a missing agent, a wrong shape or a NaN/inf action (D-41).
        """
        agents = self.agents
        if not agents:
            raise RuntimeError(f"{self}: step() after the episode ended; call reset() first")
        self._world.step(check_actions(actions, agents, FORCE_DIM))  # clipped (N, 2), D-41
        rewards, infos = self._score()  # (N,), list of N dicts
        self._t += 1
        truncated = self._t >= self.max_cycles  # D-52
        obs = self._observations()  # (N, O)
        if truncated:
            self.agents = []
        return (
            dict(zip(agents, obs, strict=True)),
            dict(zip(agents, rewards.tolist(), strict=True)),
            dict.fromkeys(agents, False),
            dict.fromkeys(agents, truncated),
            dict(zip(agents, infos, strict=True)),
        )

    def _observations(self) -> np.ndarray:
        """Every agent's observation of the current world, a fresh array of shape (N, O)."""
        return self._world.flat[self._obs_index]  # (N, O)

    @abstractmethod
    def _spawn(self, rng: np.random.Generator) -> None:
        """Draw the initial positions of an episode from ``rng``."""

    @abstractmethod
    def _score(self) -> tuple[np.ndarray, list[dict]]:
        """Rewards (N,) and per-agent infos of the step that has just moved the world."""

    @abstractmethod
    def _observation_index(self, layout: dict[str, np.ndarray]) -> np.ndarray:
        """The observation function applied to ``ParticleWorld.layout()``: (N, O) positions."""

    @abstractmethod
    def state(self) -> np.ndarray:
        """The global state, shape (state_dim,)."""


def other_indices(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Index of "every other agent": ``x[other_indices(N)]`` picks ``x[i, j]`` for j != i.

    Row i of the column index is (0, ..., i-1, i+1, ..., N-1).

    Returns
    -------
    rows : ndarray of int, shape (N, 1)
    cols : ndarray of int, shape (N, N - 1)
    """
    cols = np.nonzero(~np.eye(n, dtype=bool))[1].reshape(n, n - 1)  # (N, N - 1)
    return np.arange(n)[:, None], cols  # (N, 1), (N, N - 1)
