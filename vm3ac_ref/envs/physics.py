"""Particle physics of the multi-agent particle environments, vectorized over entities.

Appendix D takes cooperative navigation and predator-prey from \\cite{2017Lowe}
(the multi-agent particle environments, MPE) without restating their physics.
This module is that physics, written as array operations over all entities at
once, with every constant taken from the installed ``mpe2`` package
(``mpe2/_mpe_utils/core.py`` and ``simple_env.py``) and recorded in D-40:

========================  =======  ==========================================
constant                  value    mpe2 source
========================  =======  ==========================================
``dt``                    0.1      ``World.dt``
``damping``               0.25     ``World.damping``
``mass``                  1.0      ``Entity.initial_mass``
``sensitivity``           5.0      ``SimpleEnv._set_action`` (``accel=None``)
``contact_force``         100.0    ``World.contact_force`` (``1e2``)
``contact_margin``        1e-3     ``World.contact_margin``
========================  =======  ==========================================

One step (``World.step`` of MPE, no motor noise, no speed limit):

    F_i  = sensitivity * u_i + sum_{j != i, both collide} f_ij
    f_ij = contact_force * (p_i - p_j) / |p_i - p_j| * k * softplus(-(|p_i - p_j| - s_i - s_j) / k)
    p_i' = p_i + v_i * dt                       (the old velocity)
    v_i' = v_i * (1 - damping) + (F_i / mass) * dt

with k = contact_margin and softplus(y) = log(1 + e^y) = logaddexp(0, y).
The operations are written in the same order as mpe2's, so a trajectory agrees
with mpe2's bit for bit (tests/test_envs_navigation.py asserts it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ParticlePhysics:
    """Constants of the MPE particle world (D-40).

    Attributes
    ----------
    dt : float
        Integration time step (``World.dt`` = 0.1).
    damping : float
        Fraction of velocity lost per step (``World.damping`` = 0.25).
    mass : float
        Mass of every movable particle (``Entity.initial_mass`` = 1.0).
    sensitivity : float
        Force per unit of action (``SimpleEnv._set_action``: 5.0 when ``Agent.accel`` is None).
    contact_force : float
        Stiffness of the soft contact (``World.contact_force`` = 100.0).
    contact_margin : float
        Softness k of the contact's softplus penetration (``World.contact_margin`` = 1e-3).
    """

    dt: float = 0.1
    damping: float = 0.25
    mass: float = 1.0
    sensitivity: float = 5.0
    contact_force: float = 100.0
    contact_margin: float = 1e-3

    def __post_init__(self) -> None:
        for name in ("dt", "mass", "sensitivity", "contact_margin"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ParticlePhysics.{name}: expected > 0, got {getattr(self, name)}")
        if not 0 <= self.damping <= 1:
            raise ValueError(f"ParticlePhysics.damping: expected in [0, 1], got {self.damping}")
        if not self.contact_force >= 0:
            raise ValueError(
                f"ParticlePhysics.contact_force: expected >= 0, got {self.contact_force}"
            )


def pairwise(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairwise offsets ``b_j - a_i`` and distances ``|b_j - a_i|``.

    The distance is MPE's ``sqrt(sum(square(delta)))`` (for two components the
    sum is the single addition ``dx^2 + dy^2`` in either form, bit for bit).

    Parameters
    ----------
    a : ndarray, shape (N, 2)
    b : ndarray, shape (M, 2)

    Returns
    -------
    delta : ndarray, shape (N, M, 2)
        ``delta[i, j] = b_j - a_i``.
    dist : ndarray, shape (N, M)
    """
    delta = b[None, :, :] - a[:, None, :]  # (N, M, 2)
    return delta, np.sqrt(np.add.reduce(delta * delta, axis=2))  # (N, M, 2), (N, M)


def contact_pairs(collide: np.ndarray) -> np.ndarray:
    """Pairs (j, i), j != i, of particles that both take part in contacts.

    Parameters
    ----------
    collide : ndarray of bool, shape (N,)

    Returns
    -------
    ndarray of bool, shape (N, N), False on the diagonal
    """
    pairs = collide[:, None] & collide[None, :]  # (N, N)
    np.fill_diagonal(pairs, False)
    return pairs


def contact_forces(
    delta: np.ndarray,
    dist: np.ndarray,
    dist_min: np.ndarray,
    pairs: np.ndarray,
    physics: ParticlePhysics,
) -> np.ndarray:
    """Soft contact force that every particle j exerts on every particle i (D-40).

    ``f_ji = contact_force * (p_i - p_j) / d_ji * k * softplus(-(d_ji - s_i - s_j) / k)``
    (MPE ``World.get_collision_force``); zero off ``pairs`` and where two
    particles coincide (d = 0, direction undefined; MPE would return NaN).

    Parameters
    ----------
    delta, dist : ndarray, shapes (N, N, 2), (N, N)
        ``pairwise(pos, pos)``: ``delta[j, i] = p_i - p_j``.
    dist_min : ndarray, shape (N, N)
        ``s_i + s_j``, the sums of the radii.
    pairs : ndarray of bool, shape (N, N)
        ``contact_pairs(collide)``.
    physics : ParticlePhysics

    Returns
    -------
    ndarray, shape (N, N, 2)
        ``out[j, i]`` is the force on i from j; ``out[i, j] == -out[j, i]`` exactly.
    """
    k = physics.contact_margin
    penetration = np.logaddexp(0, (dist_min - dist) / k) * k  # (N, N)  = k softplus(-(d - s) / k)
    active = pairs & (dist > 0)  # (N, N)
    direction = np.divide(
        physics.contact_force * delta,
        dist[:, :, None],
        out=np.zeros(delta.shape),
        where=active[:, :, None],
    )  # (N, N, 2)
    return direction * penetration[:, :, None]  # (N, N, 2)


def net_forces(action: np.ndarray, contacts: np.ndarray, physics: ParticlePhysics) -> np.ndarray:
    """Net force ``F_i = sensitivity * u_i + sum_j f_ji`` on every particle (D-40).

    The sum runs left to right, ``((sensitivity * u_i + f_0i) + f_1i) + ...``,
    the order in which MPE's ``World.apply_environment_force`` accumulates it:
    ``np.add.reduce`` over axis 0 of a C-ordered array adds whole rows one
    after another (numpy uses pairwise summation only along the fast axis, see
    the notes of ``numpy.sum``), so the result agrees with mpe2 bit for bit.

    Parameters
    ----------
    action : ndarray, shape (N, 2)
        Actions u, already clipped to [-1, 1] (D-41).
    contacts : ndarray, shape (N, N, 2)
        ``contact_forces(...)``, ``contacts[j, i]`` on i from j.
    physics : ParticlePhysics

    Returns
    -------
    ndarray, shape (N, 2)
    """
    terms = np.concatenate([(action * physics.sensitivity)[None], contacts], axis=0)  # (1+N, N, 2)
    return np.add.reduce(terms, axis=0)  # (N, 2)


def integrate(
    pos: np.ndarray, vel: np.ndarray, force: np.ndarray, physics: ParticlePhysics
) -> tuple[np.ndarray, np.ndarray]:
    """Semi-implicit Euler step of MPE's ``World.integrate_state`` (D-40).

    ``p' = p + v * dt`` (old velocity), ``v' = v * (1 - damping) + (F / mass) * dt``.

    Parameters
    ----------
    pos, vel, force : ndarray, shape (N, 2)

    Returns
    -------
    (pos', vel') : tuple of ndarray, shape (N, 2) each
    """
    new_pos = pos + vel * physics.dt  # (N, 2)
    new_vel = vel * (1 - physics.damping) + (force / physics.mass) * physics.dt  # (N, 2)
    return new_pos, new_vel


def particle_step(
    pos: np.ndarray,
    vel: np.ndarray,
    action: np.ndarray,
    geometry: tuple[np.ndarray, np.ndarray],
    dist_min: np.ndarray,
    pairs: np.ndarray,
    physics: ParticlePhysics,
) -> tuple[np.ndarray, np.ndarray]:
    """One MPE world step for N movable particles: forces, then integration (D-40).

    Parameters
    ----------
    pos, vel : ndarray, shape (N, 2)
    action : ndarray, shape (N, 2)
        Clipped actions u in [-1, 1] (D-41).
    geometry : (ndarray (N, N, 2), ndarray (N, N))
        ``pairwise(pos, pos)`` of the current positions (the environments keep
        it from their previous step, where it served the reward and observation).
    dist_min : ndarray, shape (N, N)
        Sums of radii ``s_i + s_j``.
    pairs : ndarray of bool, shape (N, N)
        ``contact_pairs(collide)``.
    physics : ParticlePhysics

    Returns
    -------
    (pos', vel') : tuple of ndarray, shape (N, 2) each
    """
    contacts = contact_forces(*geometry, dist_min, pairs, physics)  # (N, N, 2)
    return integrate(pos, vel, net_forces(action, contacts, physics), physics)


def check_actions(actions: dict, agents: list[str], act_dim: int) -> np.ndarray:
    """Stack a ParallelEnv action dict into an (N, A) array, clip it to [-1, 1] (D-41).

    Parameters
    ----------
    actions : dict
        Agent name -> action of shape (A,); exactly the live agents.
    agents : list of str
        The live agents, in order.
    act_dim : int
        A.

    Returns
    -------
    ndarray, shape (N, A), float64

    Raises
    ------
    ValueError
        On a missing agent, an unknown agent, a wrong shape, or a NaN/inf entry.
    """
    if actions.keys() != set(agents):
        raise ValueError(
            f"actions: expected one action for each live agent {agents}, got {list(actions)}"
        )
    u = np.array([actions[a] for a in agents], dtype=np.float64)  # (N, A)
    if u.shape != (len(agents), act_dim):
        raise ValueError(f"actions: expected shape (A={act_dim},) per agent, got {u.shape[1:]}")
    if not np.isfinite(u).all():
        bad = agents[int(np.argwhere(~np.isfinite(u))[0, 0])]
        raise ValueError(f"actions: expected finite values, got {actions[bad]} for {bad}")
    return np.minimum(np.maximum(u, -1.0), 1.0)  # (N, A)  clip to [-1, 1], D-41
