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

The functions below state one equation each on fresh arrays; they are the
reference.  :class:`ParticleWorld` is what the environments step: the same
operations in the same order on buffers allocated once, with the geometry of
one step shared by the contacts of the next step, the rewards and the
observations (D-160); tests/test_envs_physics.py checks it against
:func:`particle_step` and :func:`pairwise` bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: The action bounds as 0-d arrays (NumPy converts a Python float anew on every call).
_MINUS_ONE, _ONE = np.array(-1.0), np.array(1.0)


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
    square = delta * delta  # (N, M, 2)
    return delta, np.sqrt(square[..., 0] + square[..., 1])  # (N, M, 2), (N, M)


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


class ParticleWorld:
    """N movable particles and K fixed entities, stepped in place (D-40, D-160).

    What the environments step: :func:`particle_step`, then :func:`pairwise`
    of the new positions, as the same floating-point operations in the same
    order (hence the same bits), on buffers allocated once.  One flat float64
    buffer ``flat`` holds, in this order, the views

        ``fixed`` (K, 2) | ``pos`` (N, 2) | ``vel`` (N, 2) | ``accel`` (N, 2)
        | ``delta`` (K + N, N, 2) | ``extra`` (E,)

    so that ``everything`` = [fixed; pos], ``[pos; vel]`` and ``[vel; accel]``
    (``accel = F / mass``) are contiguous blocks.  ``delta[m, i] = e_m - p_i``
    is entity m of ``everything`` seen from particle i (the fixed entities
    first, then the particles) and ``dist[m, i] = |delta[m, i]|``, in a buffer
    of its own.  The geometry measured after a step serves that step's rewards
    and observations and the contact forces of the next step.  An environment
    reads an observation as one gather ``flat[index]`` (``layout()`` gives the
    position of every view entry) and keeps values of its own in ``extra`` to
    gather them too.  The constants are 0-d arrays, which NumPy does not
    convert anew on every call as it does a Python float.

    Parameters
    ----------
    sizes : ndarray, shape (N,)
        Radii of the particles.
    collide : ndarray of bool, shape (N,)
        Which particles take part in contacts; the fixed entities never do.
    n_fixed : int
        K.
    physics : ParticlePhysics
    n_extra : int
        E, the length of ``extra``.
    """

    def __init__(
        self,
        sizes: np.ndarray,
        collide: np.ndarray,
        n_fixed: int,
        physics: ParticlePhysics,
        n_extra: int = 0,
    ) -> None:
        n = self.n = sizes.shape[0]
        self.n_fixed, self.n_extra = n_fixed, n_extra
        size = 2 * n_fixed + 6 * n + 2 * (n_fixed + n) * n + n_extra
        self.flat = np.zeros(size)  # (2K + 6N + 2(K + N)N + E,)
        views = self.views(self.flat, n, n_fixed)
        self.pos, self.vel, self.accel = views["pos"], views["vel"], views["accel"]  # (N, 2)
        self.fixed, self.delta, self.extra = views["fixed"], views["delta"], views["extra"]
        self._state, self._motion = views["state"], views["motion"]  # (2, N, 2) each
        self._everything_m = views["everything"][:, None, :]  # (K + N, 1, 2)  e_m
        self._pos_i = self.pos[None, :, :]  # (1, N, 2)  p_i
        self._build_geometry()
        self._build_contacts(sizes, collide, physics)

    @staticmethod
    def views(flat: np.ndarray, n: int, n_fixed: int) -> dict[str, np.ndarray]:
        """The named views of ``flat`` (float buffer or index array), see the class docstring.

        ``everything`` = [fixed; pos] (K + N, 2), ``state`` = [pos; vel] and
        ``motion`` = [vel; accel] (2, N, 2) overlap the others: they are what
        the geometry subtracts from and the integration multiplies and adds.
        """
        m = n_fixed + n
        cuts = np.cumsum([2 * m + 4 * n, 2 * m * n])  # (2,)
        bodies, delta, extra = np.split(flat, cuts)
        rows = bodies.reshape(m + 2 * n, 2)  # (K + 3N, 2)  [fixed; pos; vel; accel]
        kinematics = rows[n_fixed:].reshape(3, n, 2)  # (3, N, 2)  [pos; vel; accel]
        return {
            "fixed": rows[:n_fixed],
            "pos": kinematics[0],
            "vel": kinematics[1],
            "accel": kinematics[2],
            "everything": rows[:m],
            "state": kinematics[0:2],
            "motion": kinematics[1:3],
            "delta": delta.reshape(m, n, 2),
            "extra": extra,
        }

    def layout(self) -> dict[str, np.ndarray]:
        """Position in ``flat`` of every entry of each view, as ``views`` of an index array."""
        return self.views(np.arange(self.flat.size), self.n, self.n_fixed)

    def _build_geometry(self) -> None:
        """Buffers of the squares (K + N, N, 2) and of the distances (K + N, N)."""
        self._square = np.zeros(self.delta.shape)  # (K + N, N, 2)
        self._square_x, self._square_y = self._square[..., 0], self._square[..., 1]  # (K + N, N)
        self.dist = np.zeros(self.delta.shape[:2])  # (K + N, N)

    def _build_contacts(
        self, sizes: np.ndarray, collide: np.ndarray, physics: ParticlePhysics
    ) -> None:
        """Per-pair contact constants, the force terms, the integration factors, 0-d constants."""
        n, k = self.n, self.n_fixed
        dist_min = sizes[:, None] + sizes[None, :]  # (N, N)  s_i + s_j
        threshold = np.where(contact_pairs(collide), 0.0, np.inf)  # (N, N)  d > it: a contact
        self._dist_min, self._threshold = dist_min, threshold
        self._active, self._penetration = np.zeros((n, n), dtype=bool), np.zeros((n, n))
        self._terms = np.zeros((1 + n, n, 2))  # (1 + N, N, 2)  [sensitivity u; f_0.; f_1.; ...]
        self._action_term, self._contacts = self._terms[0], self._terms[1:]  # (N, 2), (N, N, 2)
        self._delta_particles = self.delta[k:]  # (N, N, 2)  delta[j, i] = p_j - p_i
        self._dist_particles = self.dist[k:]  # (N, N)
        # The same buffers with a trailing axis, broadcast over the two components.
        self._dist_3 = self._dist_particles[:, :, None]  # (N, N, 1)
        self._active_3 = self._active[:, :, None]  # (N, N, 1)
        self._penetration_3 = self._penetration[:, :, None]  # (N, N, 1)
        keep = np.array([1.0, 1 - physics.damping])[:, None, None]  # (2, 1, 1)  [pos; vel]
        self._keep = np.repeat(np.repeat(keep, n, axis=1), 2, axis=2)  # (2, N, 2)
        self._unit_mass = physics.mass == 1.0
        self._constants = {
            "zero": np.array(0.0),
            "k": np.array(physics.contact_margin),
            "minus_force": np.array(-physics.contact_force),  # -c (p_j - p_i) = c (p_i - p_j)
            "sensitivity": np.array(physics.sensitivity),
            "dt": np.array(physics.dt),
            "mass": np.array(physics.mass),
        }

    def place(self, pos: np.ndarray, vel: np.ndarray, fixed: np.ndarray) -> None:
        """Copy positions, velocities (N, 2) and fixed positions (K, 2) in; measure."""
        self.pos[...], self.vel[...], self.fixed[...] = pos, vel, fixed
        self.measure()

    def measure(self) -> None:
        """``delta[m, i] = e_m - p_i`` and ``dist = sqrt(dx^2 + dy^2)``, as :func:`pairwise`."""
        np.subtract(self._everything_m, self._pos_i, out=self.delta)  # (K + N, N, 2)
        np.multiply(self.delta, self.delta, out=self._square)  # (K + N, N, 2)
        np.add(self._square_x, self._square_y, out=self.dist)  # (K + N, N)
        np.sqrt(self.dist, out=self.dist)  # (K + N, N)

    def net_forces(self, action: np.ndarray) -> np.ndarray:
        """:func:`net_forces` of :func:`contact_forces` on the measured geometry, into ``accel``.

        ``f_ji = (-c delta[j, i]) / d_ji * (k softplus((s_i + s_j - d_ji) / k))`` for
        contacting pairs (``d_ji > 0``), 0 otherwise; ``-c delta[j, i] = c (p_i - p_j)``
        exactly, so every operation sees the reference's numbers.  The terms are
        summed in mpe2's order, ``sensitivity u_i`` first, then j = 0, 1, ...
        Returns ``accel = F / mass``, shape (N, 2).
        """
        c, dist = self._constants, self._dist_particles  # (N, N)  dist[j, i]
        contacts = self._contacts  # (N, N, 2)  contacts[j, i]: the force on i from j
        softplus = np.logaddexp(c["zero"], (self._dist_min - dist) / c["k"])  # (N, N)
        np.multiply(softplus, c["k"], out=self._penetration)  # (N, N)
        np.greater(dist, self._threshold, out=self._active)  # (N, N)
        contacts.fill(0.0)
        np.divide(
            c["minus_force"] * self._delta_particles,
            self._dist_3,
            out=contacts,
            where=self._active_3,
        )  # (N, N, 2)
        np.multiply(contacts, self._penetration_3, out=contacts)  # (N, N, 2)
        np.multiply(action, c["sensitivity"], out=self._action_term)
        np.add.reduce(self._terms, axis=0, out=self.accel)  # (N, 2)  row by row, as net_forces
        if self._unit_mass:  # F / 1 = F exactly: the division is skipped
            return self.accel
        return np.divide(self.accel, c["mass"], out=self.accel)  # (N, 2)

    def step(self, action: np.ndarray) -> None:
        """One step with clipped forces ``action`` (N, 2), as :func:`integrate`; then measure.

        ``[p'; v'] = [p; v] * [1; 1 - damping] + [v; F / mass] * dt`` (``p * 1`` is ``p``).
        """
        self.net_forces(action)
        motion = self._motion * self._constants["dt"]  # (2, N, 2)  [v dt; (F / mass) dt], old v
        np.multiply(self._state, self._keep, out=self._state)  # (2, N, 2)
        np.add(self._state, motion, out=self._state)  # (2, N, 2)  [p + v dt; v (1 - damping) + ...]
        self.measure()


def check_actions(actions: dict, agents: list[str], act_dim: int) -> np.ndarray:
    """Stack a ParallelEnv action dict into an (N, A) array, clip it to [-1, 1] (D-41).

    Parameters
    ----------
    actions : dict
        Agent name -> action of shape (A,); exactly the live agents.
    agents : list of str
        The live agents, in order (no repeats).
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
    try:
        rows = [actions[a] for a in agents]  # N entries
    except KeyError:
        rows = None
    if rows is None or len(actions) != len(agents):  # agents are distinct: same keys
        raise ValueError(
            f"actions: expected one action for each live agent {agents}, got {list(actions)}"
        )
    try:
        u = np.array(rows, dtype=np.float64)  # (N, A)
    except ValueError as err:  # rows of different lengths
        raise ValueError(f"actions: expected shape (A={act_dim},) per agent ({err})") from None
    if u.shape != (len(agents), act_dim):
        raise ValueError(f"actions: expected shape (A={act_dim},) per agent, got {u.shape[1:]}")
    # A NaN or an inf makes the sum non-finite; only then are the entries examined one by one
    # (a sum that overflows on finite entries passes that examination).
    if not math.isfinite(np.add.reduce(u, axis=None)) and not np.isfinite(u).all():
        bad = agents[int(np.argwhere(~np.isfinite(u))[0, 0])]
        raise ValueError(f"actions: expected finite values, got {actions[bad]} for {bad}")
    np.maximum(u, _MINUS_ONE, out=u)  # clip to [-1, 1], D-41
    return np.minimum(u, _ONE, out=u)  # (N, A)
