"""Continuous predator-prey (Appendix D): N predators, M = 16 preys on a 4x4 lattice.

Predators are MPE particles (:mod:`vm3ac_ref.envs.physics`, D-40) that start
uniformly in [-1, 1]^2; preys do not move and sit on a square lattice (D-48).
After each physics step a present prey m is captured when at least C
predators are within the capture radius of it at that step (D-49):

    captured_m = present_m and #{i : |p_i - y_m| < capture_radius} >= C

Each capture pays the team R1 * 2^k, where k counts the completed rounds; a
round completes when the last prey is removed, and then every prey respawns
at its lattice site at the end of that step (D-50).  The team reward is
broadcast to every predator.  Observation of predator i (D-51):

    o_i = [v_i, (p_j - p_i)_{j != i}, (y_m - p_i)_m, present_m]      (O = 2 + 2(N-1) + 3M)

The paper's settings: (N, M, C) in {(2, 16, 2), (3, 16, 1), (4, 16, 2)},
R1 = 10, T = 100.  Choices the paper leaves open are constructor arguments.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from pettingzoo.utils.conversions import aec_wrapper_fn

from vm3ac_ref.envs.particle_env import ParticleParallelEnv, other_indices
from vm3ac_ref.envs.physics import ParticlePhysics


def lattice_positions(side: int, spacing: float) -> np.ndarray:
    """Appendix D (predator-prey): the square lattice of preys, centred at the origin (D-48).

    Site ``m = r * side + c`` (row-major) is at ``((c - (side-1)/2) * spacing,
    (r - (side-1)/2) * spacing)``; with side 4 and spacing 0.5 the coordinates
    are -0.75, -0.25, 0.25, 0.75.

    Returns
    -------
    ndarray, shape (M, 2) with M = side^2
    """
    coords = (np.arange(side) - (side - 1) / 2) * spacing  # (side,)
    cols, rows = np.meshgrid(coords, coords)  # (side, side) each
    return np.stack([cols.ravel(), rows.ravel()], axis=1)  # (M, 2)


def captures(
    dist_preys: np.ndarray, present: np.ndarray, capture_radius: float, needed: int
) -> np.ndarray:
    """Appendix D (predator-prey): which preys are captured at this step (D-49).

    ``captured_m = present_m and #{i : d(p_i, y_m) < capture_radius} >= C``.

    Parameters
    ----------
    dist_preys : ndarray, shape (N, M)
        Distances from predators (after the physics step) to the lattice sites y.
    present : ndarray of bool, shape (M,)
    capture_radius : float
    needed : int
        C, predators needed at once.

    Returns
    -------
    ndarray of bool, shape (M,)
    """
    near = dist_preys < capture_radius  # (N, M)
    return present & (np.add.reduce(near, axis=0) >= needed)  # (M,)


def capture_reward(n_captured: int, rounds_done: int, base_reward: float) -> float:
    """Appendix D (predator-prey): team reward ``R1 * 2^k * n`` for n captures in round k (D-50)."""
    return base_reward * 2.0**rounds_done * n_captured


def predator_prey_observations(
    vel: np.ndarray,
    to_predators: np.ndarray,
    to_preys: np.ndarray,
    present: np.ndarray,
    others: tuple[np.ndarray, np.ndarray],
    observe_velocity: bool = True,
) -> np.ndarray:
    """Appendix D (predator-prey): every predator's observation (D-51).

    ``o_i = [v_i (if observe_velocity), (p_j - p_i)_{j != i}, (y_m - p_i)_m, present_m]``;
    an absent prey keeps its slot (its lattice site) with flag 0, so O is fixed.

    Parameters
    ----------
    vel : ndarray, shape (N, 2)
    to_predators : ndarray, shape (N, N, 2)
        ``to_predators[i, j] = p_j - p_i``.
    to_preys : ndarray, shape (N, M, 2)
        ``to_preys[i, m] = y_m - p_i``.
    present : ndarray of bool, shape (M,)
    others : (ndarray (N, 1), ndarray (N, N - 1)) of int
        ``other_indices(N)``.
    observe_velocity : bool

    Returns
    -------
    ndarray, shape (N, O) with O = 2 * observe_velocity + 2(N - 1) + 3M
    """
    n = vel.shape[0]
    flags = np.broadcast_to(present.astype(np.float64), (n, present.size))  # (N, M)
    parts = [to_predators[others].reshape(n, -1), to_preys.reshape(n, -1), flags]
    return np.concatenate([vel, *parts] if observe_velocity else parts, axis=1)  # (N, O)


class PredatorPreyEnv(ParticleParallelEnv):
    """Continuous predator-prey as a PettingZoo ParallelEnv (Appendix D).

    Parameters
    ----------
    n_predators : int
        N (2, 3 or 4 in the paper).
    capture_needed : int
        C, predators needed at once to capture (2, 1, 2 in the paper); 1 <= C <= N.
    lattice_side : int
        Preys per lattice row; M = side^2 (4, so M = 16, in the paper).
    max_cycles : int
        T (100 in the paper).
    capture_reward : float
        R1 (10 in the paper), doubled after each full round.
    lattice_spacing : float
        Distance between neighbouring preys, 0.5 (D-48).
    predator_size : float
        Predator radius for contacts, 0.075 (simple_tag's adversary, D-48).
    capture_radius : float
        0.125 = predator radius 0.075 + prey radius 0.05 (simple_tag's collision rule, D-49).
    spawn_range : float
        Predators spawn uniformly in [-spawn_range, spawn_range]^2, 1.0 (D-48).
    observe_velocity : bool
        Whether o_i starts with the predator's own velocity (True, D-51).
    predators_collide : bool
        Soft contacts between predators (True, D-52).
    physics : ParticlePhysics
        The MPE constants (D-40).
    render_mode : None
    """

    metadata: ClassVar[dict] = {
        "name": "predator_prey_v0",
        "render_modes": [],
        "is_parallelizable": True,
    }

    def __init__(
        self,
        n_predators: int = 2,
        capture_needed: int = 2,
        lattice_side: int = 4,
        max_cycles: int = 100,
        capture_reward: float = 10.0,
        lattice_spacing: float = 0.5,
        predator_size: float = 0.075,
        capture_radius: float = 0.125,
        spawn_range: float = 1.0,
        observe_velocity: bool = True,
        predators_collide: bool = True,
        physics: ParticlePhysics | None = None,
        render_mode: str | None = None,
    ) -> None:
        if not 1 <= capture_needed <= n_predators:
            raise ValueError(
                f"capture_needed: expected 1 <= C <= n_predators = {n_predators}, "
                f"got {capture_needed}"
            )
        if lattice_side < 1 or not (lattice_spacing > 0 and capture_radius > 0):
            raise ValueError(
                "lattice_side >= 1, lattice_spacing > 0, capture_radius > 0 expected, got "
                f"{lattice_side}, {lattice_spacing}, {capture_radius}"
            )
        n_preys = lattice_side**2
        self.capture_needed = int(capture_needed)
        self.capture_reward = float(capture_reward)
        self.capture_radius = float(capture_radius)
        self.spawn_range = float(spawn_range)
        self.observe_velocity = bool(observe_velocity)
        self.preys = lattice_positions(lattice_side, lattice_spacing)  # (M, 2)
        self._others = other_indices(n_predators)  # (N, 1), (N, N - 1)
        super().__init__(
            [f"predator_{i}" for i in range(n_predators)],
            2 * self.observe_velocity + 2 * (n_predators - 1) + 3 * n_preys,
            4 * n_predators + n_preys + 1,
            max_cycles,
            sizes=np.full(n_predators, float(predator_size)),  # (N,)
            collide=np.full(n_predators, bool(predators_collide)),  # (N,)  D-52
            fixed=self.preys,
            physics=ParticlePhysics() if physics is None else physics,
            render_mode=render_mode,
            n_extra=n_preys,  # the prey flags, D-51
        )
        self._dist_preys = self._world.dist[:n_preys].T  # (N, M)  |y_m - p_i|, preys first
        self._set_present(np.ones(n_preys, dtype=bool), 0)  # (M,); reset draws the episode

    def set_state(
        self, pos: np.ndarray, vel: np.ndarray, present: np.ndarray, rounds_done: int
    ) -> None:
        """Place the world by hand: positions, velocities (N, 2), present (M,), rounds done k."""
        m = self.preys.shape[0]
        if present.dtype != bool or present.shape != (m,):
            raise ValueError(
                f"present: expected bool of shape {(m,)}, got {present.dtype} {present.shape}"
            )
        self._set_world(pos, vel, self.preys)
        self._set_present(present.copy(), int(rounds_done))

    def _set_present(self, present: np.ndarray, rounds_done: int) -> None:
        """Keep the prey flags (M,) and the rounds done; copy the flags into the world buffer."""
        self._present, self._rounds = present, rounds_done
        self._world.extra[...] = present  # (M,)  1.0 / 0.0, gathered into the observations

    def _spawn(self, rng: np.random.Generator) -> None:
        n = self._n
        pos = rng.uniform(-self.spawn_range, self.spawn_range, (n, 2))  # (N, 2)  D-48
        self.set_state(pos, np.zeros((n, 2)), np.ones(self.preys.shape[0], dtype=bool), 0)

    def _score(self) -> tuple[np.ndarray, list[dict]]:
        caught = captures(
            self._dist_preys, self._present, self.capture_radius, self.capture_needed
        )  # (M,)
        n_caught = int(np.count_nonzero(caught))
        team = capture_reward(n_caught, self._rounds, self.capture_reward)
        present = self._present & ~caught if n_caught else self._present  # (M,)
        if not np.count_nonzero(present):  # D-50: the round is complete, every prey respawns
            self._set_present(np.ones_like(present), self._rounds + 1)
        elif n_caught:
            self._set_present(present, self._rounds)
        info = {"captured": n_caught, "rounds_done": self._rounds}
        return np.full(self._n, team), [dict(info) for _ in range(self._n)]

    def _observation_index(self, layout: dict[str, np.ndarray]) -> np.ndarray:
        m, delta = self.preys.shape[0], layout["delta"]  # delta[m, i] = e_m - p_i, preys first
        to_preys, to_predators = delta[:m].transpose(1, 0, 2), delta[m:].transpose(1, 0, 2)
        return predator_prey_observations(
            layout["vel"],
            to_predators,
            to_preys,
            layout["extra"],  # the prey flags' positions; the function only copies them
            self._others,
            self.observe_velocity,
        )  # (N, O)

    def state(self) -> np.ndarray:
        """Global state ``[p (N*2), v (N*2), present (M), k]``, shape (4N + M + 1,) (D-47)."""
        return np.concatenate(
            [
                self._pos.ravel(),
                self._vel.ravel(),
                self._present.astype(np.float64),
                [float(self._rounds)],
            ]
        )


def parallel_env(**kwargs) -> PredatorPreyEnv:
    """The predator-prey ParallelEnv; keyword arguments as in :class:`PredatorPreyEnv`."""
    return PredatorPreyEnv(**kwargs)


#: The AEC form (``pettingzoo.utils.parallel_to_aec``), used by pettingzoo's max_cycles_test.
env = aec_wrapper_fn(parallel_env)
