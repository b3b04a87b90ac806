"""Cooperative navigation (Appendix D), the paper's N = L = 3, T = 50 task.

N agents and L landmarks on the plane.  Every step each agent applies a 2-D
force; the particle physics is that of MPE's ``simple_spread``
(:mod:`vm3ac_ref.envs.physics`, D-40).  The reward of agent i is

    r_i = R1 + R3 * 1[every landmark occupied] - R2 * c_i
    R1  = -sum_l min_j |p_j - q_l|

with R2 = 10 and R3 = 1 (Appendix D); c_i counts the other agents that agent
i collides with (D-44).  The shared terms R1 and R3 are broadcast to every
agent, the collision term is local (D-45).  Observation of agent i (D-46):

    o_i = [v_i, p_i, q_1 - p_i, ..., q_L - p_i, p_j - p_i for j != i]   (O = 4 + 2L + 2(N-1))

Everything the paper leaves open is a constructor argument with the value of
mpe2's ``simple_spread`` as default: agent radius 0.15, occupied = nearest
agent closer than 0.1, collision = centres closer than the sum of the radii,
spawn uniform in [-1, 1]^2 (D-42..D-44).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from pettingzoo.utils.conversions import aec_wrapper_fn

from vm3ac_ref.envs.particle_env import ParticleParallelEnv, other_indices
from vm3ac_ref.envs.physics import ParticlePhysics


def navigation_rewards(
    dist_agents: np.ndarray,
    dist_landmarks: np.ndarray,
    agent_size: float,
    occupy_radius: float,
    collision_penalty: float,
    occupied_bonus: float,
    per_partner: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Appendix D (cooperative navigation): the reward of every agent after a step.

    ``r_i = -sum_l min_j d(p_j, q_l) + R3 * 1[all l: min_j d(p_j, q_l) < occupy_radius] - R2 c_i``
    where ``c_i = #{j != i : d(p_i, p_j) < 2 * agent_size}`` (D-43, D-44); with
    ``per_partner=False``, ``c_i`` is 1 if agent i collides with anyone, else 0.

    Parameters
    ----------
    dist_agents : ndarray, shape (N, N)
        Distances between agents after the step.
    dist_landmarks : ndarray, shape (N, L)
        Distances from agents to landmarks after the step.
    agent_size : float
        Agent radius (0.15, D-42).
    occupy_radius : float
        A landmark is occupied when its nearest agent is closer than this (0.1, D-43).
    collision_penalty : float
        R2 (10 in Appendix D).
    occupied_bonus : float
        R3 (1 in Appendix D).
    per_partner : bool
        Count collisions per partner (mpe2's rule, default) or once per agent (D-44).

    Returns
    -------
    rewards : ndarray, shape (N,)
    occupied : ndarray of bool, shape (L,)
    collisions : ndarray of int, shape (N,)
        Number of other agents each agent collides with.
    """
    nearest = np.minimum.reduce(dist_landmarks, axis=0)  # (L,)
    occupied = nearest < occupy_radius  # (L,)  D-43
    colliding = dist_agents < 2 * agent_size  # (N, N)  D-44; the diagonal (d = 0) counts too
    collisions = np.add.reduce(colliding, axis=1, initial=-1)  # (N,)  -1: the agent itself
    hits = collisions if per_partner else np.minimum(collisions, 1)  # (N,)
    all_occupied = np.count_nonzero(occupied) == occupied.size
    shared = occupied_bonus * all_occupied - float(np.add.reduce(nearest))  # R1 + R3, D-45
    return shared - collision_penalty * hits, occupied, collisions  # (N,)


def navigation_observations(
    pos: np.ndarray,
    vel: np.ndarray,
    to_agents: np.ndarray,
    to_landmarks: np.ndarray,
    others: tuple[np.ndarray, np.ndarray],
) -> np.ndarray:
    """Appendix D (cooperative navigation): every agent's observation (D-46).

    ``o_i = [v_i, p_i, (q_l - p_i)_l, (p_j - p_i)_{j != i}]``, the layout of
    mpe2's ``simple_spread`` without its (always zero) communication slots.

    Parameters
    ----------
    pos, vel : ndarray, shape (N, 2)
    to_agents : ndarray, shape (N, N, 2)
        ``to_agents[i, j] = p_j - p_i``.
    to_landmarks : ndarray, shape (N, L, 2)
        ``to_landmarks[i, l] = q_l - p_i``.
    others : (ndarray (N, 1), ndarray (N, N - 1)) of int
        ``other_indices(N)``.

    Returns
    -------
    ndarray, shape (N, 4 + 2L + 2(N - 1))
    """
    n = pos.shape[0]
    parts = [vel, pos, to_landmarks.reshape(n, -1), to_agents[others].reshape(n, -1)]
    return np.concatenate(parts, axis=1)  # (N, O)


class NavigationEnv(ParticleParallelEnv):
    """Cooperative navigation as a PettingZoo ParallelEnv (Appendix D).

    Parameters
    ----------
    n_agents : int
        N (3 in the paper).
    n_landmarks : int
        L (3 in the paper).
    max_cycles : int
        T, the episode length (50 in the paper).
    collision_penalty : float
        R2 (10 in the paper); each collision costs -R2.
    occupied_bonus : float
        R3 (1 in the paper), given to all when every landmark is occupied.
    agent_size : float
        Agent radius, 0.15 as in simple_spread (D-42).
    occupy_radius : float
        Occupation distance, 0.1 as in simple_spread (D-43).
    spawn_range : float
        Agents and landmarks spawn uniformly in [-spawn_range, spawn_range]^2, 1.0 (D-42).
    per_partner : bool
        Collisions counted per partner (True, simple_spread's rule) or once per agent (D-44).
    physics : ParticlePhysics
        The MPE constants (D-40).
    render_mode : None
    """

    metadata: ClassVar[dict] = {
        "name": "navigation_v0",
        "render_modes": [],
        "is_parallelizable": True,
    }

    def __init__(
        self,
        n_agents: int = 3,
        n_landmarks: int = 3,
        max_cycles: int = 50,
        collision_penalty: float = 10.0,
        occupied_bonus: float = 1.0,
        agent_size: float = 0.15,
        occupy_radius: float = 0.1,
        spawn_range: float = 1.0,
        per_partner: bool = True,
        physics: ParticlePhysics | None = None,
        render_mode: str | None = None,
    ) -> None:
        if n_agents < 1 or n_landmarks < 1:
            raise ValueError(f"n_agents, n_landmarks: expected >= 1, got {n_agents}, {n_landmarks}")
        if not (agent_size > 0 and occupy_radius > 0 and spawn_range > 0):
            raise ValueError(
                "agent_size, occupy_radius, spawn_range: expected > 0, got "
                f"{agent_size}, {occupy_radius}, {spawn_range}"
            )
        self.n_landmarks = n_landmarks
        self.collision_penalty = float(collision_penalty)
        self.occupied_bonus = float(occupied_bonus)
        self.agent_size = float(agent_size)
        self.occupy_radius = float(occupy_radius)
        self.spawn_range = float(spawn_range)
        self.per_partner = bool(per_partner)
        self._others = other_indices(n_agents)  # (N, 1), (N, N - 1)
        super().__init__(
            [f"agent_{i}" for i in range(n_agents)],
            4 + 2 * n_landmarks + 2 * (n_agents - 1),
            4 * n_agents + 2 * n_landmarks,
            max_cycles,
            sizes=np.full(n_agents, self.agent_size),  # (N,)
            collide=np.ones(n_agents, dtype=bool),  # (N,)  only agents collide, D-42
            fixed=np.zeros((n_landmarks, 2)),  # (L, 2), drawn by reset
            physics=ParticlePhysics() if physics is None else physics,
            render_mode=render_mode,
        )
        dist = self._world.dist  # (L + N, N)  dist[m, i] = |e_m - p_i|, landmarks first
        self._dist_landmarks = dist[:n_landmarks].T  # (N, L)
        self._dist_agents = dist[n_landmarks:]  # (N, N), symmetric

    def set_state(self, pos: np.ndarray, vel: np.ndarray, landmarks: np.ndarray) -> None:
        """Place the world by hand: agent positions (N, 2), velocities (N, 2), landmarks (L, 2)."""
        self._set_world(pos, vel, landmarks)

    def _spawn(self, rng: np.random.Generator) -> None:
        n = self._n
        draws = rng.uniform(-self.spawn_range, self.spawn_range, (n + self.n_landmarks, 2))
        # D-42: agents first, then landmarks -- the order of simple_spread's reset_world
        self._set_world(draws[:n], np.zeros((n, 2)), draws[n:])

    def _score(self) -> tuple[np.ndarray, list[dict]]:
        rewards, occupied, collisions = navigation_rewards(
            self._dist_agents,
            self._dist_landmarks,
            self.agent_size,
            self.occupy_radius,
            self.collision_penalty,
            self.occupied_bonus,
            self.per_partner,
        )
        n_occupied = np.count_nonzero(occupied)
        return rewards, [{"collisions": c, "occupied": n_occupied} for c in collisions.tolist()]

    def _observation_index(self, layout: dict[str, np.ndarray]) -> np.ndarray:
        k, delta = self.n_landmarks, layout["delta"]  # delta[m, i] = e_m - p_i, landmarks first
        to_landmarks, to_agents = delta[:k].transpose(1, 0, 2), delta[k:].transpose(1, 0, 2)
        return navigation_observations(
            layout["pos"], layout["vel"], to_agents, to_landmarks, self._others
        )  # (N, O)

    def state(self) -> np.ndarray:
        """Global state ``[p (N*2), v (N*2), q (L*2)]``, shape (4N + 2L,) (D-47)."""
        return np.concatenate([self._pos.ravel(), self._vel.ravel(), self._fixed.ravel()])


def parallel_env(**kwargs) -> NavigationEnv:
    """The cooperative navigation ParallelEnv; keyword arguments as in :class:`NavigationEnv`."""
    return NavigationEnv(**kwargs)


#: The AEC form (``pettingzoo.utils.parallel_to_aec``), used by pettingzoo's max_cycles_test.
env = aec_wrapper_fn(parallel_env)
