"""Particle physics (vm3ac_ref.envs.physics) against a plain loop and closed forms."""

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.spatial.distance import cdist

from vm3ac_ref.envs.physics import (
    ParticlePhysics,
    ParticleWorld,
    check_actions,
    contact_forces,
    contact_pairs,
    integrate,
    net_forces,
    pairwise,
    particle_step,
)

#: Closed forms evaluated with math.* in a different order: a few ulps of the magnitudes.
CLOSED_FORM_RTOL = 1e-12
#: scipy's cdist computes the same sqrt of two squares, possibly in another order.
CDIST_RTOL = 1e-15

PHYSICS = ParticlePhysics()


def loop_world_step(pos, vel, action, sizes, collide, physics):
    """MPE ``World.step`` for movable agents, written as mpe2 writes it: a loop over pairs."""
    n = len(pos)
    p_force = [action[i] * physics.sensitivity for i in range(n)]
    for a in range(n):
        for b in range(a + 1, n):
            if not (collide[a] and collide[b]):
                continue
            delta = pos[a] - pos[b]
            dist = np.sqrt(np.sum(np.square(delta)))
            if dist == 0:  # D-40: coincident particles exert no force (mpe2: NaN)
                continue
            k = physics.contact_margin
            penetration = np.logaddexp(0, -(dist - (sizes[a] + sizes[b])) / k) * k
            force = physics.contact_force * delta / dist * penetration
            p_force[a] = force + p_force[a]
            p_force[b] = -force + p_force[b]
    new_pos = np.array([pos[i] + vel[i] * physics.dt for i in range(n)])
    new_vel = np.array(
        [
            vel[i] * (1 - physics.damping) + (p_force[i] / physics.mass) * physics.dt
            for i in range(n)
        ]
    )
    return new_pos, new_vel


def vector_step(pos, vel, action, sizes, collide, physics=PHYSICS):
    dist_min = sizes[:, None] + sizes[None, :]
    return particle_step(
        pos, vel, action, pairwise(pos, pos), dist_min, contact_pairs(collide), physics
    )


@settings(max_examples=40)
@given(
    n=st.integers(1, 6),
    seed=st.integers(0, 2**32 - 1),
    spread=st.sampled_from([0.2, 0.5, 2.0]),
)
@example(n=4, seed=0, spread=0.2)
def test_vectorized_step_equals_mpe_loop_bitwise(n, seed, spread):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-spread, spread, (n, 2))
    vel = rng.normal(size=(n, 2))
    action = rng.uniform(-1, 1, (n, 2))
    sizes = rng.uniform(0.05, 0.2, n)
    collide = rng.random(n) < 0.8
    want_pos, want_vel = loop_world_step(pos, vel, action, sizes, collide, PHYSICS)
    got_pos, got_vel = vector_step(pos, vel, action, sizes, collide)
    np.testing.assert_array_equal(got_pos, want_pos)
    np.testing.assert_array_equal(got_vel, want_vel)


@settings(max_examples=30)
@given(
    n=st.integers(1, 5),
    n_fixed=st.integers(0, 4),
    seed=st.integers(0, 2**32 - 1),
    spread=st.sampled_from([0.2, 0.5, 2.0]),
    mass=st.sampled_from([1.0, 2.5]),
    coincide=st.booleans(),
)
@example(n=4, n_fixed=2, seed=0, spread=0.2, mass=1.0, coincide=True)
def test_particle_world_equals_the_reference_functions_bitwise(
    n, n_fixed, seed, spread, mass, coincide
):
    # ParticleWorld (what the environments step) against particle_step and pairwise.
    rng = np.random.default_rng(seed)
    physics = ParticlePhysics(mass=mass)
    pos, vel = rng.uniform(-spread, spread, (n, 2)), rng.normal(size=(n, 2))
    if coincide and n >= 2:
        pos[1], vel[1] = pos[0], vel[0]  # stays coincident: no force between them (D-40)
    fixed, sizes = rng.uniform(-1, 1, (n_fixed, 2)), rng.uniform(0.05, 0.2, n)
    collide = rng.random(n) < 0.8
    world = ParticleWorld(sizes, collide, n_fixed, physics)
    world.place(pos, vel, fixed)
    dist_min, pairs = sizes[:, None] + sizes[None, :], contact_pairs(collide)
    for _ in range(4):
        action = rng.uniform(-1, 1, (n, 2))
        pos, vel = particle_step(pos, vel, action, pairwise(pos, pos), dist_min, pairs, physics)
        world.step(action)
        np.testing.assert_array_equal(world.pos, pos)
        np.testing.assert_array_equal(world.vel, vel)
        delta, dist = pairwise(pos, np.concatenate([fixed, pos]))  # (N, K + N, 2): observer first
        np.testing.assert_array_equal(world.delta, delta.transpose(1, 0, 2))
        np.testing.assert_array_equal(world.dist, dist.T)
    assert np.all(np.isfinite(world.vel))


def test_contact_force_of_one_pair_matches_closed_form():
    d, s = 0.25, 0.15  # overlapping: centres 0.25 apart, radii sum 0.3
    pos = np.array([[0.0, 0.0], [d, 0.0]])
    sizes = np.array([s, s])
    contacts = contact_forces(
        *pairwise(pos, pos),
        sizes[:, None] + sizes[None, :],
        contact_pairs(np.ones(2, bool)),
        PHYSICS,
    )
    k, c = PHYSICS.contact_margin, PHYSICS.contact_force
    magnitude = c * k * math.log1p(math.exp((2 * s - d) / k))  # k softplus((s_i + s_j - d) / k)
    # contacts[j, i] is the force on i from j: particle 0 is pushed to -x, particle 1 to +x.
    np.testing.assert_allclose(contacts[1, 0], [-magnitude, 0.0], rtol=CLOSED_FORM_RTOL)
    np.testing.assert_allclose(contacts[0, 1], [magnitude, 0.0], rtol=CLOSED_FORM_RTOL)
    np.testing.assert_array_equal(contacts[0, 0], [0.0, 0.0])


@settings(max_examples=30)
@given(n=st.integers(2, 6), seed=st.integers(0, 2**32 - 1))
def test_contact_forces_are_exactly_antisymmetric(n, seed):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-0.3, 0.3, (n, 2))
    sizes = np.full(n, 0.15)
    f = contact_forces(
        *pairwise(pos, pos),
        sizes[:, None] + sizes[None, :],
        contact_pairs(np.ones(n, bool)),
        PHYSICS,
    )
    np.testing.assert_array_equal(f, -f.transpose(1, 0, 2))


def test_coincident_and_non_colliding_particles_exert_no_force():
    pos = np.array([[0.1, 0.1], [0.1, 0.1], [0.15, 0.1]])
    sizes = np.full(3, 0.15)
    collide = np.array([True, True, False])
    f = contact_forces(
        *pairwise(pos, pos), sizes[:, None] + sizes[None, :], contact_pairs(collide), PHYSICS
    )
    assert np.all(np.isfinite(f))
    np.testing.assert_array_equal(f, np.zeros((3, 3, 2)))


def test_free_motion_matches_geometric_closed_form():
    # No force: v_t = (1 - damping)^t v_0 and p_t = p_0 + dt v_0 (1 - r^t) / (1 - r).
    r = 1 - PHYSICS.damping
    p0, v0 = np.array([[0.3, -0.2]]), np.array([[1.5, 0.5]])
    pos, vel = p0, v0
    for _ in range(12):
        pos, vel = integrate(pos, vel, np.zeros((1, 2)), PHYSICS)
    np.testing.assert_allclose(vel, r**12 * v0, rtol=CLOSED_FORM_RTOL)
    np.testing.assert_allclose(
        pos, p0 + PHYSICS.dt * v0 * (1 - r**12) / (1 - r), rtol=CLOSED_FORM_RTOL
    )


def test_constant_force_reaches_terminal_velocity():
    # v' = r v + F dt / m has the fixed point v* = F dt / (m (1 - r)) = 5 * 0.1 / 0.25 = 2.
    vel = np.zeros((1, 2))
    for _ in range(200):
        _, vel = integrate(np.zeros((1, 2)), vel, np.array([[5.0, -5.0]]), PHYSICS)
    np.testing.assert_allclose(vel, [[2.0, -2.0]], rtol=CLOSED_FORM_RTOL)


def test_net_force_adds_sensitivity_times_action_first():
    action = np.array([[0.2, -1.0], [1.0, 0.5]])
    contacts = np.zeros((2, 2, 2))
    np.testing.assert_array_equal(net_forces(action, contacts, PHYSICS), 5.0 * action)


def test_pairwise_matches_scipy_cdist():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(4, 2)), rng.normal(size=(6, 2))
    delta, dist = pairwise(a, b)
    np.testing.assert_allclose(dist, cdist(a, b), rtol=CDIST_RTOL)
    np.testing.assert_array_equal(delta[2, 5], b[5] - a[2])


@pytest.mark.parametrize("field", ["dt", "mass", "sensitivity", "contact_margin"])
def test_physics_rejects_non_positive_constants(field):
    with pytest.raises(ValueError, match=field):
        ParticlePhysics(**{field: 0.0})


def test_physics_rejects_damping_outside_unit_interval():
    with pytest.raises(ValueError, match="damping"):
        ParticlePhysics(damping=1.5)


def test_check_actions_clips_out_of_range_entries():
    u = check_actions({"a": np.array([3.0, -0.5]), "b": np.array([-7.0, 1.0])}, ["a", "b"], 2)
    np.testing.assert_array_equal(u, [[1.0, -0.5], [-1.0, 1.0]])


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_check_actions_rejects_non_finite(bad):
    with pytest.raises(ValueError, match=r"finite.*for b"):
        check_actions({"a": np.zeros(2), "b": np.array([0.0, bad])}, ["a", "b"], 2)


def test_check_actions_rejects_missing_agent_and_wrong_shape():
    with pytest.raises(ValueError, match="each live agent"):
        check_actions({"a": np.zeros(2)}, ["a", "b"], 2)
    with pytest.raises(ValueError, match="shape"):
        check_actions({"a": np.zeros(3), "b": np.zeros(3)}, ["a", "b"], 2)
