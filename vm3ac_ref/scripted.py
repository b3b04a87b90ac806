"""Scripted reference policies: what a return means in each environment of the paper.

``vm3ac baseline --env ENV --policy random zero script --episodes M --seed S``
prints one JSON line per policy with the mean return over M episodes, in the
unit of every evaluation (the sum over an episode's steps of the mean reward
over agents, D-92), from the evaluation starts of a training run with root
seed ``S`` and ``eval_seed`` E (:func:`evaluation_starts`): with M equal to
that run's ``eval_episodes`` they are exactly the episodes its evaluations
play.  Engineering decision D-187.

The policies, every one a map from the observations ``o (N, O)`` to actions
``a (N, A)`` in [-1, 1]:

- ``random``: every entry uniform on [-1, 1], i.i.d. (the warm-up policy, D-64);
- ``zero``: ``a = 0`` (no force, no torque);
- ``script``, one hand-written controller per environment family:

  * cooperative navigation: at the episode start the landmarks are assigned
    to the agents by the minimum-total-distance matching (Hungarian
    algorithm, ``scipy.optimize.linear_sum_assignment`` on the initial
    state); then agent i steers to its landmark with the proportional-
    derivative force ``K_P (q_l - p_i) - K_D v_i`` plus a repulsion
    ``K_REPEL (SAFE_DISTANCE - d_ij) (p_i - p_j) / d_ij`` from every agent j
    closer than ``SAFE_DISTANCE`` (a collision costs 10 per step, an occupied
    landmark set pays 1), clipped to [-1, 1], all read from its own observation;
  * predator-prey: with ``capture_needed = 1`` each predator chases the
    nearest present prey; with more, every predator chases the present prey
    nearest to the predators' centroid (so that C of them meet there), with
    the same PD force;
  * multi-walker: each walker runs, on its own observation and without
    regard to the package or its neighbours, the hand-written gait of
    gymnasium's ``BipedalWalkerHeuristics`` (a three-state machine of PD
    targets on hips and knees), vectorized over walkers;
  * the coordination games (``vm3ac_ref.envs.coordination``): the optimum.

The coordination games have four more references (:data:`COORDINATION_POLICIES`,
D-271), constant joint actions read from the game's ``CoordinationSpec`` (optimum 0 the best):

- ``optimum``: every agent plays its part of optimum 0 (the same as ``script``);
- ``competing``: optimum 1, the competing equilibrium (the other side or goal where
  the game is symmetric; the wide basin's optimum in the relative-overgeneralization game);
- ``miscoordination``: agent 0 plays its part of optimum 0, the others of optimum 1;
- ``independent``: at every episode start each agent picks optimum 0's or optimum
  1's part with probability 1/2 on its own and keeps it (what independent sampling of
  the two, or an independent per-agent latent, does).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from vm3ac_ref.seeding import ENV_SEED_HIGH, child_seed, evaluation_seeds

if TYPE_CHECKING:  # imported when a script is made: the CLI starts without the environments
    from vm3ac_ref.envs.multiwalker import MultiwalkerEnv
    from vm3ac_ref.envs.navigation import NavigationEnv
    from vm3ac_ref.envs.predator_prey import PredatorPreyEnv

POLICIES = ("random", "zero", "script")
#: The references of the coordination games only (module docstring).
COORDINATION_POLICIES = ("optimum", "competing", "miscoordination", "independent")
# PD gains of the particle scripts (force per unit distance / per unit velocity), and the
# navigation script's repulsion: agents closer than SAFE_DISTANCE (centres; they collide
# below 2 * 0.15) push apart with K_REPEL per unit of the shortfall.  Chosen on a coarse grid
# over 40 episodes of the evaluation starts of root seed 1 (not those of the seeds the tests
# and the replication report): mean return +10.9 there, against +6.0 without repulsion.
K_P, K_D = 3.0, 1.0
SAFE_DISTANCE, K_REPEL = 0.34, 20.0
# Multi-walker gait: the constants of gymnasium's BipedalWalkerHeuristics (its SPEED, "will
# fall forward on higher speed", and SUPPORT_KNEE_ANGLE).  Observation entries used: hull
# angle 0, angular velocity 1, vx 2, vy 3, then per leg l (offset 5 l): hip angle 4, hip
# speed 5, knee angle + 1 6, knee speed 7, ground contact 8 (pettingzoo's multiwalker_base).
GAIT_SPEED, GAIT_SUPPORT_KNEE = 0.29, 0.1


def evaluation_starts(seed: int, eval_seed: int, episodes: int, n_agents: int) -> np.ndarray:
    """The reset seeds ``(M,)`` of the evaluations of a run with root seed ``seed`` (D-173).

    The same as :func:`vm3ac_ref.train.evaluate_actor` draws: key ``eval_seed``
    of the run's evaluation stream, then ``M`` draws in [0, 2^31 - 1).
    """
    seeds = evaluation_seeds(seed, eval_seed, n_agents)
    return np.random.default_rng(seeds.env).integers(0, ENV_SEED_HIGH, size=int(episodes))


def pd_force(to_target: np.ndarray, vel: np.ndarray) -> np.ndarray:
    """``clip(K_P * to_target - K_D * vel, -1, 1)``: ``(N, 2), (N, 2) -> (N, 2)``."""
    return np.clip(K_P * to_target - K_D * vel, -1.0, 1.0)


class ZeroPolicy:
    """``a = 0`` for every agent."""

    def __init__(self, n_agents: int, act_dim: int):
        self.shape = (n_agents, act_dim)

    def reset(self, obs: np.ndarray, x: np.ndarray) -> None:
        """Nothing to remember."""

    def act(self, obs: np.ndarray) -> np.ndarray:
        """``(N, A)`` zeros."""
        return np.zeros(self.shape)


class RandomPolicy(ZeroPolicy):
    """Every action entry uniform on [-1, 1] from ``rng``."""

    def __init__(self, n_agents: int, act_dim: int, rng: np.random.Generator):
        super().__init__(n_agents, act_dim)
        self.rng = rng

    def act(self, obs: np.ndarray) -> np.ndarray:
        """``(N, A)`` uniform draws."""
        return self.rng.uniform(-1.0, 1.0, size=self.shape)


class NavigationScript:
    """Landmark assignment (Hungarian, on the initial state) and a PD force to it.

    Observation of agent i (D-46): ``[v_i, p_i, (q_l - p_i)_l, (p_j - p_i)_{j != i}]``;
    state ``[p (N*2), v (N*2), q (L*2)]`` (D-47).
    """

    def __init__(self, env: NavigationEnv):
        self.n, self.n_landmarks = len(env.possible_agents), env.n_landmarks
        self.target = np.zeros(self.n, dtype=np.int64)  # (N,)

    def reset(self, obs: np.ndarray, x: np.ndarray) -> None:
        """Assign landmarks by the minimum total distance from the initial state ``x``."""
        from scipy.optimize import linear_sum_assignment

        n, k = self.n, self.n_landmarks
        p = x[: 2 * n].reshape(n, 2)  # (N, 2)
        q = x[4 * n : 4 * n + 2 * k].reshape(k, 2)  # (L, 2)
        cost = np.linalg.norm(p[:, None, :] - q[None, :, :], axis=-1)  # (N, L)
        rows, cols = linear_sum_assignment(cost)
        self.target = np.full(n, -1, dtype=np.int64)  # (N,), -1: no landmark (N > L)
        self.target[rows] = cols

    def act(self, obs: np.ndarray) -> np.ndarray:
        """PD force towards the assigned landmark and away from near agents (own observation)."""
        n, k = self.n, self.n_landmarks
        vel = obs[:, 0:2]  # (N, 2)
        to_landmarks = obs[:, 4 : 4 + 2 * k].reshape(n, k, 2)  # (N, L, 2)
        to_target = to_landmarks[np.arange(n), np.maximum(self.target, 0)]  # (N, 2)
        to_target = np.where(self.target[:, None] >= 0, to_target, 0.0)  # (N, 2)
        to_others = obs[:, 4 + 2 * k :].reshape(n, n - 1, 2)  # (N, N-1, 2)  p_j - p_i
        d = np.linalg.norm(to_others, axis=-1, keepdims=True)  # (N, N-1, 1)
        away = -to_others / np.maximum(d, np.finfo(float).tiny) * (SAFE_DISTANCE - d)
        repel = np.where(d < SAFE_DISTANCE, away, 0.0).sum(axis=1)  # (N, 2)
        return np.clip(K_P * to_target - K_D * vel + K_REPEL * repel, -1.0, 1.0)  # (N, 2)


class PredatorPreyScript:
    """Chase the nearest present prey (C = 1) or the one nearest the team's centroid (C > 1).

    Observation of predator i (D-51): ``[v_i, (p_j - p_i)_{j != i}, (y_m - p_i)_m, present_m]``.
    """

    def __init__(self, env: PredatorPreyEnv):
        self.n, self.m = len(env.possible_agents), env.preys.shape[0]
        self.needed, self.has_vel = env.capture_needed, env.observe_velocity

    def reset(self, obs: np.ndarray, x: np.ndarray) -> None:
        """Nothing to remember: the target is chosen anew at every step."""

    def act(self, obs: np.ndarray) -> np.ndarray:
        """PD force towards the chosen prey, from each predator's own observation."""
        n, m, v = self.n, self.m, 2 * self.has_vel
        vel = obs[:, 0:2] if self.has_vel else np.zeros((n, 2))  # (N, 2)
        others = obs[:, v : v + 2 * (n - 1)].reshape(n, n - 1, 2)  # (N, N-1, 2)  p_j - p_i
        to_preys = obs[:, v + 2 * (n - 1) : v + 2 * (n - 1) + 2 * m].reshape(n, m, 2)
        present = obs[:, -m:] > 0.5  # (N, M)
        if self.needed == 1:
            origin = np.zeros((n, 1, 2))  # (N, 1, 2) each predator itself
        else:
            origin = others.sum(axis=1, keepdims=True) / n  # (N, 1, 2) centroid - p_i
        dist = np.linalg.norm(to_preys - origin, axis=-1)  # (N, M)
        dist = np.where(present, dist, np.inf)  # (N, M)
        target = np.argmin(dist, axis=1)  # (N,)
        to_target = to_preys[np.arange(n), target]  # (N, 2)
        return pd_force(to_target, vel)  # (N, 2)


class MultiwalkerScript:
    """Each walker on its own runs the hand-written gait of gymnasium's BipedalWalker.

    The state machine of ``gymnasium.envs.box2d.bipedal_walker.BipedalWalkerHeuristics``
    (stay on one leg, put the other down, push off; PD targets on hips and
    knees, a hull-angle correction and a vertical-speed damping), vectorized
    over walkers.  A multi-walker observation starts with the 24 entries of a
    BipedalWalker observation (pettingzoo's ``multiwalker_base``), so the gait
    reads them unchanged and ignores its neighbours and the package.  As in
    the original, a target of exactly 0 counts as no target, and, as in its
    demo loop, an episode's first action is 0 and the gait starts from the
    observation after it (started from the reset observation instead, the
    walkers fall within about 150 steps: mean return +4.7 against +53.3 on 8
    episodes of mw3, root seed 1).
    """

    STAY_ON_ONE_LEG, PUT_OTHER_DOWN, PUSH_OFF = 1, 2, 3

    def __init__(self, env: MultiwalkerEnv):
        self.n = len(env.possible_agents)
        self.reset(None, None)

    def reset(self, obs: np.ndarray | None, x: np.ndarray | None) -> None:
        """Every walker stands on leg 1 with leg 0 moving; the next action is the first (0)."""
        self.state = np.full(self.n, self.STAY_ON_ONE_LEG)  # (N,)
        self.moving = np.zeros(self.n, dtype=np.int64)  # (N,) the moving leg, 0 or 1
        self.knee = np.full(self.n, GAIT_SUPPORT_KNEE)  # (N,) supporting knee angle
        self.started = False

    def _advance(self, s: np.ndarray, hip: np.ndarray, knee: np.ndarray) -> None:
        """The three states in order (a step may pass several); targets into ``hip, knee``."""
        rows, mv = np.arange(self.n), self.moving
        sp = 1 - mv  # (N,) the supporting leg
        vx = s[:, 2]  # (N,)
        m = self.state == self.STAY_ON_ONE_LEG
        hip[rows[m], mv[m]], knee[rows[m], mv[m]] = 1.1, -0.6
        self.knee = np.where(m, self.knee + 0.03 + 0.03 * (vx > GAIT_SPEED), self.knee)
        self.knee = np.where(m, np.minimum(self.knee, GAIT_SUPPORT_KNEE), self.knee)
        knee[rows[m], sp[m]] = self.knee[m]
        self.state[m & (s[rows, 4 + 5 * sp] < 0.10)] = self.PUT_OTHER_DOWN  # support behind
        m = self.state == self.PUT_OTHER_DOWN
        hip[rows[m], mv[m]], knee[rows[m], mv[m]] = 0.1, GAIT_SUPPORT_KNEE
        knee[rows[m], sp[m]] = self.knee[m]
        down = m & (s[rows, 8 + 5 * mv] != 0)  # the moving leg touches the ground
        self.state[down] = self.PUSH_OFF
        self.knee = np.where(down, np.minimum(s[rows, 6 + 5 * mv], GAIT_SUPPORT_KNEE), self.knee)
        m = self.state == self.PUSH_OFF
        knee[rows[m], mv[m]], knee[rows[m], sp[m]] = self.knee[m], 1.0
        done = m & ((s[rows, 6 + 5 * sp] > 0.88) | (vx > 1.2 * GAIT_SPEED))
        self.state[done] = self.STAY_ON_ONE_LEG
        self.moving = np.where(done, 1 - mv, mv)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """``(N, 4)`` torques (hip 0, knee 0, hip 1, knee 1) of every walker's own gait."""
        s = obs  # (N, 31)
        if not self.started:  # the demo loop's first action
            self.started = True
            return np.zeros((self.n, 4))
        hip, knee = np.full((self.n, 2), np.nan), np.full((self.n, 2), np.nan)  # (N, 2) each
        self._advance(s, hip, knee)
        legs = np.array([0, 5])  # (2,) offsets of leg 0 and leg 1 in the observation
        hip_on = np.isfinite(hip) & (hip != 0)  # (N, 2)
        knee_on = np.isfinite(knee) & (knee != 0)  # (N, 2)
        hip_todo = np.where(hip_on, 0.9 * (hip - s[:, 4 + legs]) - 0.25 * s[:, 5 + legs], 0.0)
        knee_todo = np.where(knee_on, 4.0 * (knee - s[:, 6 + legs]) - 0.25 * s[:, 7 + legs], 0.0)
        hip_todo = hip_todo - (0.9 * (0 - s[:, :1]) - 1.5 * s[:, 1:2])  # keep the hull level
        knee_todo = knee_todo - 15.0 * s[:, 3:4]  # damp the vertical speed
        a = np.stack([hip_todo[:, 0], knee_todo[:, 0], hip_todo[:, 1], knee_todo[:, 1]], axis=1)
        return np.clip(0.5 * a, -1.0, 1.0)  # (N, 4)


class ConstantPolicy:
    """Play the joint action ``joint (N, A)`` at every step (a coordination game's reference)."""

    def __init__(self, joint: np.ndarray):
        self.joint = np.array(joint, dtype=np.float64)  # (N, A)

    def reset(self, obs: np.ndarray, x: np.ndarray) -> None:
        """Nothing to remember."""

    def act(self, obs: np.ndarray) -> np.ndarray:
        """``(N, A)``: the constant joint action."""
        return self.joint.copy()


class IndependentChoicePolicy(ConstantPolicy):
    """Each agent picks one of ``choices (K, N, A)`` uniformly at every episode start, alone."""

    def __init__(self, choices: np.ndarray, rng: np.random.Generator):
        self.choices = np.array(choices, dtype=np.float64)  # (K, N, A)
        self.rng = rng
        super().__init__(self.choices[0])

    def reset(self, obs: np.ndarray, x: np.ndarray) -> None:
        """Draw every agent's choice ``(N,)`` and keep it for the episode."""
        k, n = self.choices.shape[:2]
        pick = self.rng.integers(0, k, size=n)  # (N,)
        self.joint = self.choices[pick, np.arange(n)]  # (N, A)


class OptimumScript(ConstantPolicy):
    """The ``script`` of a coordination game: optimum 0 of its ``CoordinationSpec``."""

    def __init__(self, env):
        super().__init__(env.coordination_spec().optima[0])


def coordination_policy(name: str, env, rng: np.random.Generator):
    """Reference ``name`` of :data:`COORDINATION_POLICIES` for the ArrayEnv ``env``."""
    from vm3ac_ref.envs.registry import coordination_spec

    spec = coordination_spec(env)
    if spec is None:
        raise ValueError(
            f"policy {name!r}: only for the coordination games (coordination-n2, overgen-n2, "
            f"meeting-n2, ...), not for {type(env.env).__name__}"
        )
    optima = spec.optima  # (K, N, A)
    if name == "optimum":
        return ConstantPolicy(optima[0])
    if name == "competing":
        return ConstantPolicy(optima[1])
    if name == "miscoordination":
        return ConstantPolicy(np.concatenate([optima[0, :1], optima[1, 1:]]))  # (N, A)
    return IndependentChoicePolicy(optima[:2], rng)


def scripts() -> tuple:
    """``(environment class, its script)`` pairs (imported here: the CLI starts without them)."""
    from vm3ac_ref.envs.coordination import RepeatedGameEnv
    from vm3ac_ref.envs.multiwalker import MultiwalkerEnv
    from vm3ac_ref.envs.navigation import NavigationEnv
    from vm3ac_ref.envs.predator_prey import PredatorPreyEnv

    return (
        (NavigationEnv, NavigationScript),
        (PredatorPreyEnv, PredatorPreyScript),
        (MultiwalkerEnv, MultiwalkerScript),
        (RepeatedGameEnv, OptimumScript),
    )


def make_policy(name: str, env, rng: np.random.Generator):
    """Policy ``name`` of ``POLICIES`` for the ArrayEnv ``env``."""
    if name == "zero":
        return ZeroPolicy(env.n_agents, env.act_dim)
    if name == "random":
        return RandomPolicy(env.n_agents, env.act_dim, rng)
    if name in COORDINATION_POLICIES:
        return coordination_policy(name, env, rng)
    if name != "script":
        raise ValueError(f"policy: expected one of {POLICIES}, got {name!r}")
    for kind, script in scripts():
        if isinstance(env.env, kind):
            return script(env.env)
    raise ValueError(
        f"policy 'script': no scripted controller for {type(env.env).__name__}; "
        f"one exists for {[k.__name__ for k, _ in scripts()]}"
    )


def rollout(env, policy, seed: int) -> float:
    """One episode from ``env.reset(seed)``: ``sum_t mean_i r^i_t`` (D-92)."""
    obs, x = env.reset(seed=int(seed))
    policy.reset(obs, x)
    total, done = 0.0, False
    while not done:
        res = env.step(policy.act(obs))
        total += float(np.mean(res.rewards))  # D-92
        obs, done = res.obs, bool(res.terminated or res.truncated)
    return total


@dataclass(frozen=True)
class BaselineResult:
    """The returns ``(M,)`` of a scripted policy over the evaluation starts."""

    env: str
    env_kwargs: dict
    policy: str
    seed: int
    eval_seed: int
    returns: np.ndarray

    def record(self) -> dict:
        """The JSON line of ``vm3ac baseline`` (read by ``vm3ac report --baselines``)."""
        from vm3ac_ref.evaluate import RETURN_UNIT

        r = self.returns
        return {
            "env": self.env, "env_kwargs": self.env_kwargs, "policy": self.policy,
            "seed": self.seed, "eval_seed": self.eval_seed, "episodes": int(r.size),
            "return_mean": float(r.mean()), "return_std": float(r.std()), "return": RETURN_UNIT,
        }  # fmt: skip


def baseline(
    env_name: str,
    policy: str,
    episodes: int,
    seed: int = 0,
    eval_seed: int = 0,
    env_kwargs: dict | None = None,
) -> BaselineResult:
    """Returns of ``policy`` over the ``episodes`` evaluation starts of root seed ``seed``.

    The random policy draws from a child of the evaluation's environment
    seed (so its actions, like the starts, are fixed by ``seed`` and ``eval_seed``).
    """
    if int(episodes) < 1:
        raise ValueError(f"episodes: expected >= 1, got {episodes}")
    from vm3ac_ref.run import make_env

    env_kwargs = dict(env_kwargs or {})
    env = make_env(env_name, env_kwargs)  # arguments the constructor refuses: one line (D-206)
    try:
        starts = evaluation_starts(seed, eval_seed, episodes, env.n_agents)  # (M,)
        phase = evaluation_seeds(seed, eval_seed, env.n_agents)
        pi = make_policy(policy, env, np.random.default_rng(child_seed(phase.env, 0)))
        returns = np.array([rollout(env, pi, s) for s in starts])  # (M,)
    finally:
        env.close()
    return BaselineResult(env_name, env_kwargs, policy, int(seed), int(eval_seed), returns)


# ------------------------------------------------------------------ the CLI
def add_subparser(sub) -> None:
    """``vm3ac baseline --env ENV [--policy ...] [--episodes M] [--seed S] [--eval-seed E]``."""
    b = sub.add_parser("baseline", help="returns of scripted reference policies")
    b.add_argument("--env", required=True, help="environment (cn3, pp2, ..., or a registry name)")
    b.add_argument(
        "--policy",
        nargs="+",
        choices=POLICIES + COORDINATION_POLICIES,
        default=list(POLICIES),
        help="default: random zero script; the coordination games also have "
        + " ".join(COORDINATION_POLICIES),
    )
    b.add_argument("--episodes", type=int, default=10, help="episodes (default 10)")
    b.add_argument("--seed", type=int, default=0, help="root seed whose evaluation starts to use")
    b.add_argument("--eval-seed", type=int, default=0, dest="eval_seed", help="default 0")
    b.add_argument(
        "--env-set",
        nargs="+",
        action="extend",
        default=[],
        dest="env_set",
        metavar="NAME=VALUE",
        help="an environment constructor argument, as for vm3ac train",
    )


def cmd_baseline(args: argparse.Namespace) -> int:
    """``vm3ac baseline``: one JSON line per policy on stdout."""
    kwargs = {}
    if args.env_set:
        from vm3ac_ref.run import parse_env_sets

        kwargs = parse_env_sets(args.env_set)
    for policy in args.policy:
        res = baseline(args.env, policy, args.episodes, args.seed, args.eval_seed, kwargs)
        print(json.dumps(res.record()), flush=True)
    return 0
