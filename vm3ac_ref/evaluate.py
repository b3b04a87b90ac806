"""Decentralized execution (Sec. 4.2, Algorithm 1 of Appendix C): evaluation episodes.

At execution every agent i acts on its own observation o^i_t only, with its
own policy pi^i(. | o^i_t, z_t), and without communication.  The latent z_t
is chosen by ``exec_z`` (decision D-65):

* ``zero``: z_t = 0 at every step (Algorithm 1, "z_t = 0").
* ``shared_seed``: Sec. 4.2 -- every agent owns a Gaussian generator built from
  one seed distributed once at the start of the execution phase and draws
  z_t ~ N(0, I) from it at each step; the N generators are equal, so the
  agents share z_t i.i.d. over time with no message exchanged.
* ``independent``: each agent's latent generator has its own seed (a negative
  control: the latent is no longer common).

The policy noise eps^i_t comes from a per-agent generator in every mode;
``eval_action = "mean"`` takes tanh of the mean instead of a sample.

The other algorithms act through the hooks of :mod:`vm3ac_ref.algorithms`:
MAVEN's agents each draw the episode's categorical latent once, at the
episode start, from their latent generator (shared seed: the same k for
every agent; ``independent``: one k per agent; ``zero`` is read as shared,
D-145); MADDPG's policy is deterministic and is executed as ``mu(o)``
(D-146).

Seeds of one execution phase (one evaluation) are a pure function of the
run's evaluation stream and a key (decision D-93), so an evaluation is
reproducible from the checkpoint alone and resuming a run needs no
evaluation state.  Training evaluates every time with the same key, the
run's ``eval_seed`` (D-173): the same starts and the same agents' seeds at
every evaluation, for every algorithm at the same run seed, and with the
mean action and the sampled action alike (:func:`evaluate_actions`).  The
return of an episode is the sum over its steps of the mean reward over
agents (the y-axis of Fig. 3, D-92).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from vm3ac_ref._checks import NonFiniteError
from vm3ac_ref.algorithms import NO_LATENT, algorithm_for
from vm3ac_ref.batch import Dims
from vm3ac_ref.coordination import CoordinationSpec, coordination_summary
from vm3ac_ref.flat import FlatParams
from vm3ac_ref.guard import guard_error, raise_if_nonfinite
from vm3ac_ref.seeding import ENV_SEED_HIGH, ExecutionSeeds

EXEC_Z_MODES = ("zero", "shared_seed", "independent")
EVAL_ACTIONS = ("sample", "mean")
# What a return is (D-92), said wherever a return is reported.
RETURN_UNIT = "sum over the episode's steps of the mean reward over agents (D-92)"


class DecentralizedAgents:
    """The N agents' private generators during one execution phase.

    Agent i holds ``latent_rngs[i]`` and ``noise_rngs[i]``, built by itself
    from the phase's seeds; nothing is exchanged between agents afterwards.
    The generators are N distinct objects, so drawing from them is a loop
    over agents by design; the policy forward is one call for all agents.
    ``cfg`` is any algorithm's configuration; its hooks
    (:mod:`vm3ac_ref.algorithms`) say what a latent is: a fresh Gaussian per
    step by default, MAVEN's categorical ``k^i`` drawn at
    :meth:`start_episode`.
    """

    def __init__(self, seeds: ExecutionSeeds, exec_z: str, dims: Dims, cfg):
        if exec_z not in EXEC_Z_MODES:
            raise ValueError(f"exec_z: expected one of {EXEC_Z_MODES}, got {exec_z!r}")
        if len(seeds.agent_noise) != dims.n_agents:
            raise ValueError(
                f"seeds: expected {dims.n_agents} agents, got {len(seeds.agent_noise)}"
            )
        self.alg = algorithm_for(cfg)
        self.exec_z, self.dims, self.cfg = self.alg.exec_z_mode(exec_z), dims, cfg  # D-145
        self.dtype = np.dtype(cfg.dtype)
        self.noise_rngs = [np.random.default_rng(s) for s in seeds.agent_noise]
        if self.exec_z == "shared_seed":
            latent_seeds = [seeds.shared_latent] * dims.n_agents
        else:
            latent_seeds = list(seeds.agent_latent)
        self.latent_rngs = [np.random.default_rng(s) for s in latent_seeds]
        self.latents = [NO_LATENT] * dims.n_agents  # each agent's episode latent k^i

    def start_episode(self, params: Mapping[str, FlatParams], x0: np.ndarray) -> None:
        """Each agent's episode latent ``k^i`` from its own latent generator (D-145).

        ``params`` is the state's parameter buffers, ``x0 (X,)`` the episode's
        first centralized input (MAVEN's learned ``p(z | x_0)`` reads both).
        Draws nothing for algorithms without an episode latent.
        """
        x0 = np.asarray(x0, dtype=self.dtype)  # (X,)
        hook, cfg, dims = self.alg.episode_latent, self.cfg, self.dims
        self.latents = [hook(r, params, x0, cfg, dims) for r in self.latent_rngs]

    def step_noise(self) -> tuple[np.ndarray, np.ndarray]:
        """Each agent's own ``z^i_t`` and ``eps^i_t``: ``z (N, 1, Z)``, ``eps (N, 1, A)``."""
        Z, A, N = self.cfg.latent_dim, self.dims.act_dim, self.dims.n_agents
        if self.exec_z == "zero":
            z = np.zeros((N, 1, Z), dtype=self.dtype)  # (N, 1, Z), Algorithm 1
        else:
            pairs = zip(self.latent_rngs, self.latents, strict=True)
            z = np.stack([self.alg.step_latent(r, k, self.cfg) for r, k in pairs])  # (N, 1, Z)
        eps = np.stack([r.standard_normal((1, A), dtype=self.dtype) for r in self.noise_rngs])
        return z, eps  # (N, 1, Z), (N, 1, A)

    def act(self, actor: FlatParams, obs: np.ndarray, mean: bool) -> np.ndarray:
        """Every agent's action from its own observation: ``obs (N, O)`` -> ``a (N, A)``.

        A deterministic policy (MADDPG) is executed as ``mu(o)`` whatever
        ``mean`` says (D-146).
        """
        z, eps = self.step_noise()
        o = np.asarray(obs, dtype=self.dtype)[:, None, :]  # (N, 1, O)
        mean = mean or self.alg.deterministic_policy  # D-146
        a = self.alg.policy_act(actor, o, z, eps, self.cfg, self.dims, mean=mean)  # (N, 1, A)
        return a[:, 0, :]  # (N, A)


@dataclass(frozen=True)
class EvalResult:
    """Returns and lengths of the M episodes of one evaluation, ``(M,)`` each.

    ``final_actions (M, N, A)`` holds every episode's last joint action (what
    the coordination games' outcomes are read from, docs/coordination.md).
    """

    returns: np.ndarray
    lengths: np.ndarray
    final_actions: np.ndarray | None = None

    @property
    def mean(self) -> float:
        """Mean return over the M episodes."""
        return float(np.mean(self.returns))

    @property
    def std(self) -> float:
        """Standard deviation of the return over the M episodes (ddof = 0)."""
        return float(np.std(self.returns))


def run_episode(
    env,
    agents: DecentralizedAgents,
    params: Mapping[str, FlatParams],
    seed: int,
    mean: bool,
    where: str = "in an evaluation episode",
) -> tuple[float, int, np.ndarray]:
    """One episode of decentralized execution from ``env.reset(seed)``: ``(return, length, a_T)``.

    ``a_T (N, A)`` is the episode's last joint action.

    ``params`` holds the state's buffers (``params["actor"]`` acts).  The
    return is ``sum_t mean_i r^i_t`` (D-92).  A NaN or inf in what the
    environment returns or in an action raises ``FloatingPointError``
    naming the quantity, ``where`` (which episode of the evaluation) and
    the agent, never the step inside the episode (D-192).
    """
    try:
        obs, x0 = env.reset(seed=int(seed))
        agents.start_episode(params, x0)
        total, t, done, action = 0.0, 0, False, None
        while not done:
            action = agents.act(params["actor"], obs, mean)  # (N, A)
            raise_if_nonfinite(action, "evaluation action", where, env.agents)
            res = env.step(action)
            t += 1
            raise_if_nonfinite(res.rewards, "evaluation reward", where, env.agents)
            total += float(np.mean(res.rewards))  # D-92
            obs, done = res.obs, bool(res.terminated or res.truncated)
    except NonFiniteError as e:  # the adapter's or the policy's input check
        raise guard_error(e, where, env.agents, "evaluation policy output") from None
    return total, t, action


def evaluate_policy(
    env,
    actor: FlatParams,
    cfg,
    dims: Dims,
    seeds: ExecutionSeeds,
    episodes: int,
    exec_z: str = "zero",
    eval_action: str = "sample",
    params: Mapping[str, FlatParams] | None = None,
) -> EvalResult:
    """Decentralized execution of ``actor`` for ``episodes`` episodes (one execution phase).

    The agents build their generators once from ``seeds`` (D-65, D-93) and
    keep them over the phase's episodes; episode k starts from
    ``env.reset(seed_k)`` with ``seed_k`` the k-th draw from ``seeds.env``.
    ``cfg`` is the configuration of any algorithm of
    :mod:`vm3ac_ref.algorithms`; ``params`` are the state's other buffers
    where an episode latent needs them (MAVEN's learned ``p(z | x_0)`` reads
    ``params["latent"]``); its ``"actor"`` is replaced by ``actor``.
    """
    if int(episodes) < 1:
        raise ValueError(f"episodes: expected >= 1, got {episodes}")
    if eval_action not in EVAL_ACTIONS:
        raise ValueError(f"eval_action: expected one of {EVAL_ACTIONS}, got {eval_action!r}")
    agents = DecentralizedAgents(seeds, exec_z, dims, cfg)
    buffers = {**(params or {}), "actor": actor}
    env_seeds = np.random.default_rng(seeds.env).integers(0, ENV_SEED_HIGH, size=int(episodes))
    M, mean = len(env_seeds), eval_action == "mean"
    out = [
        run_episode(env, agents, buffers, s, mean, f"in episode {k + 1} of {M} ({eval_action})")
        for k, s in enumerate(env_seeds)
    ]
    returns = np.array([r for r, _, _ in out], dtype=np.float64)  # (M,)
    lengths = np.array([t for _, t, _ in out], dtype=np.int64)  # (M,)
    final = np.stack([a for _, _, a in out]).astype(np.float64)  # (M, N, A)
    return EvalResult(returns=returns, lengths=lengths, final_actions=final)


def evaluate_actions(
    env,
    actor: FlatParams,
    cfg,
    dims: Dims,
    seeds: ExecutionSeeds,
    episodes: int,
    exec_z: str = "zero",
    params: Mapping[str, FlatParams] | None = None,
    actions: tuple[str, ...] = EVAL_ACTIONS,
) -> dict[str, EvalResult]:
    """:func:`evaluate_policy` with each action of ``actions``, from the same ``seeds``.

    Every execution starts from the same reset seeds and builds the same
    agents' generators, so they differ only in how the action is taken
    (D-173).  A deterministic policy (MADDPG, D-146) acts the same way
    whatever the action, so it is executed once and its result reported for
    each.
    """
    out: dict[str, EvalResult] = {}
    for action in actions:
        if out and algorithm_for(cfg).deterministic_policy:
            out[action] = next(iter(out.values()))  # D-146: mu(o) either way
            continue
        out[action] = evaluate_policy(
            env, actor, cfg, dims, seeds, episodes, exec_z, action, params=params
        )
    return out


# ------------------------------------------------------------ measured coordination
#: The executions under which coordination is measured (docs/coordination.md 3):
#: (exec_z, eval_action), the latent z = 0 (Algorithm 1) or shared (Sec. 4.2), with the
#: sampled action or the mean action (the policy's mode for each latent).
COORDINATION_EXECUTIONS = (
    ("zero", "sample"),
    ("shared_seed", "sample"),
    ("zero", "mean"),
    ("shared_seed", "mean"),
)


def _summary_keys(spec: CoordinationSpec) -> list[str]:
    """The keys of ``coordination_summary`` in column order."""
    keys = [*(f"outcome_{k}" for k in range(spec.n_optima)), "outcome_none"]
    return [*keys, "mi_plugin", "mi_miller_madow"]


def coordination_columns(spec: CoordinationSpec) -> tuple[str, ...]:
    """The evals.csv columns a coordination game adds (docs/coordination.md 3, D-280).

    For each execution ``(mode, action)`` of :data:`COORDINATION_EXECUTIONS`
    (prefix ``coord_<mode>_<action>_``): ``outcome_<k>`` the fraction of episodes
    whose last joint action is at optimum k (``spec.optimum_names[k]``, the best
    first), ``outcome_none``, ``mi_plugin`` and ``mi_miller_madow`` (nats, the mean
    over agent pairs of the discretised actions), ``return``; then
    ``coord_mean_a<i>_<d>``, the deterministic joint action (mean action, z = 0)
    at the end of an episode.
    """
    keys = [*_summary_keys(spec), "return"]
    prefixes = [f"coord_{mode}_{action}" for mode, action in COORDINATION_EXECUTIONS]
    cols = [f"{prefix}_{key}" for prefix in prefixes for key in keys]
    cols += [f"coord_mean_a{i}_{d}" for i in range(spec.n_agents) for d in range(spec.act_dim)]
    return tuple(cols)


def coordination_values(
    env,
    actor: FlatParams,
    cfg,
    dims: Dims,
    seeds: ExecutionSeeds,
    episodes: int,
    spec: CoordinationSpec,
    params: Mapping[str, FlatParams] | None = None,
) -> list[float]:
    """The values of :func:`coordination_columns`, in that order (D-280).

    Each execution is :func:`evaluate_policy` from the same ``seeds`` as the
    run's returns (D-173), so ``coord_zero_sample_return`` equals the sampled
    return of a run executed with z = 0; the deterministic readout is one
    episode with the mean action and z = 0.
    """
    values: list[float] = []
    for mode, action in COORDINATION_EXECUTIONS:
        res = evaluate_policy(env, actor, cfg, dims, seeds, episodes, mode, action, params)
        summary = coordination_summary(spec, res.final_actions)
        values += [*(summary[key] for key in _summary_keys(spec)), res.mean]
    det = evaluate_policy(env, actor, cfg, dims, seeds, 1, "zero", "mean", params)
    return values + det.final_actions[0].ravel().tolist()  # (N * A,) joint action
