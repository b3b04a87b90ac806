"""The networks of VM3-AC (Sec. 4), stacked over agents: specs, layouts, inputs, heads.

Per agent ``i`` (Sec. 4, table:app1; all MLPs have ``cfg.hidden`` ReLU layers):

* policy ``pi^i(a | o^i, z)``: ``MLP_phi([o^i, z]) -> [m, l_raw]``, a tanh-squashed
  diagonal Gaussian (derivations 1.4 item 2, D-67);
* twin critics ``Q^{i,1}, Q^{i,2}(x, a)`` on ``[x, a^1, ..., a^N]`` (I-SAC:
  ``[o^i, a^i]``), linear heads (derivations 1.5 item 6, erratum E14; D-68);
* the value ``V^i(x)`` (I-SAC: ``V^i(o^i)``) and its target ``V_bar^i``, linear heads;
* the variational mean ``mu_xi^i([o^i, o^j, a^i, onehot_N(j)])``, shared over the
  partners ``j != i``, with a tanh head (derivations 1.4 item 3, 1.5 item 4; D-69).

Parameters of one network kind are stacked over agents (``W (N, in, out)``);
the twin critics are one stack of ``2N`` networks, ``Q^{i,k}`` at index
``(k - 1) N + i``.  Parameters live in three flat buffers (D-66): ``actor``
(``policy/*`` then ``qxi/*``), ``critic`` (``q/*`` then ``v/*``) and
``target`` (``v/*``).  Every function here is pure; a backward takes the cache
its forward returned.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from vm3ac_ref.batch import Dims, Noise
from vm3ac_ref.config import VM3ACConfig
from vm3ac_ref.distributions import clamp_log_std, clamp_log_std_backward
from vm3ac_ref.flat import FlatParams, pack_buffers
from vm3ac_ref.nn import MLPSpec, mlp_apply, mlp_backward_partial, mlp_init


# --------------------------------------------------------- specs and parameters
def network_specs(dims: Dims, cfg: VM3ACConfig) -> dict[str, MLPSpec]:
    """MLP specs of every network kind: ``policy``, ``qxi`` (iff ``cfg.uses_mi``), ``q``, ``v``.

    Input widths: policy ``O + Z``; q_xi ``2 O + A + N``; centralized critics
    ``X + N A`` (Q) and ``X`` (V); decentralized (I-SAC) ``O + A`` and ``O``.
    """
    N, O, A, X = dims.n_agents, dims.obs_dim, dims.act_dim, dims.x_dim
    h = tuple(cfg.hidden)
    specs = {"policy": MLPSpec(O + cfg.latent_dim, h, 2 * A, "none")}  # [m, l_raw], D-67
    if cfg.uses_mi:
        specs["qxi"] = MLPSpec(2 * O + A + N, h, A, "tanh")  # D-69, derivations 1.5 item 6
    q_in, v_in = (X + N * A, X) if cfg.centralized else (O + A, O)  # D-68
    specs["q"] = MLPSpec(q_in, h, 1, "none")
    specs["v"] = MLPSpec(v_in, h, 1, "none")
    return specs


def network_stacks(dims: Dims, cfg: VM3ACConfig) -> dict[str, tuple[MLPSpec, int]]:
    """``{kind: (spec, stack size)}``: N networks per kind, except the twin critics (2N)."""
    n = dims.n_agents
    sizes = {"policy": n, "qxi": n, "q": 2 * n, "v": n}
    return {kind: (spec, sizes[kind]) for kind, spec in network_specs(dims, cfg).items()}


# The tensors of each flat buffer, by network kind (D-66).
BUFFER_GROUPS = {"actor": ("policy", "qxi"), "critic": ("q", "v"), "target": ("v",)}


def stack_layouts(
    groups: Mapping[str, tuple[str, ...]], stacks: Mapping[str, tuple[MLPSpec, int]]
) -> dict[str, dict[str, tuple[int, ...]]]:
    """Names ``kind/tensor`` and shapes of each buffer ``{buf: kinds}`` of ``groups``.

    ``stacks`` is ``{kind: (spec, stack size)}``; a kind it lacks is skipped,
    and a buffer left without tensors is omitted.
    """
    layouts: dict[str, dict[str, tuple[int, ...]]] = {}
    for buf, kinds in groups.items():
        shapes = {
            f"{kind}/{name}": shape
            for kind in kinds
            if kind in stacks
            for name, shape in stacks[kind][0].param_shapes(stacks[kind][1]).items()
        }
        if shapes:
            layouts[buf] = shapes
    return layouts


def init_buffers(
    rng: np.random.Generator,
    groups: Mapping[str, tuple[str, ...]],
    stacks: Mapping[str, tuple[MLPSpec, int]],
    dtype,
) -> dict[str, FlatParams]:
    """Initial flat buffers of :func:`stack_layouts` ``(groups, stacks)`` (D-03).

    ``mlp_init`` of every stack in the order of ``stacks`` (the draw order),
    then each buffer copies its kinds' tensors (a kind in two buffers, e.g.
    V and its target, starts equal in both).
    """
    arrays = {}
    for kind, (spec, n) in stacks.items():
        params = mlp_init(rng, spec, n, np.dtype(dtype))
        arrays.update({f"{kind}/{k}": v for k, v in params.items()})  # "policy/W0" (n, I, H)
    return pack_buffers(arrays, stack_layouts(groups, stacks))


def buffer_layouts(dims: Dims, cfg: VM3ACConfig) -> dict[str, dict[str, tuple[int, ...]]]:
    """Names and shapes of the ``actor``, ``critic`` and ``target`` buffers (D-66)."""
    return stack_layouts(BUFFER_GROUPS, network_stacks(dims, cfg))


def init_networks(rng: np.random.Generator, dims: Dims, cfg: VM3ACConfig) -> dict[str, FlatParams]:
    """Initial ``actor``, ``critic`` and ``target`` buffers (D-03, D-66).

    Draw order: policy, q_xi (if present), q (all 2N), v; then ``V_bar <- V``
    (derivations Sec. 0, "psi_bar <- psi at init").
    """
    return init_buffers(rng, BUFFER_GROUPS, network_stacks(dims, cfg), cfg.dtype)


def agent_slice(params: Mapping[str, np.ndarray], sl: slice) -> dict[str, np.ndarray]:
    """The parameters of the stacked networks ``sl`` (views), e.g. critic 1 = ``slice(0, N)``."""
    return {k: v[sl] for k, v in params.items()}


# --------------------------------------------------------------------- policy
def latent_stack(noise: Noise) -> np.ndarray:
    """``[z, z^2, ..., z^L]``: the generating latent first, then the extra ones; ``(L, B, Z)``."""
    return np.concatenate([noise.z[None], noise.z_extra], axis=0)  # (L, B, Z)


def policy_input(obs: np.ndarray, z: np.ndarray) -> np.ndarray:
    """``[o^k, z]`` for every agent: ``obs (N, B, O)``, ``z (B, Z)`` shared or ``(N, B, Z)``.

    Returns ``(N, B, O + Z)``; with ``Z = 0`` this is ``obs`` itself (copied).
    """
    n, b, _ = obs.shape
    z_nb = np.broadcast_to(z, (n, b, z.shape[-1]))  # (N, B, Z)
    return np.concatenate([obs, z_nb], axis=-1)  # (N, B, O + Z)


def policy_forward(policy: Mapping[str, np.ndarray], inp: np.ndarray, cfg: VM3ACConfig):
    """Gaussian head of pi^k before squashing (derivations 1.4 item 2, D-05, D-67).

    ``MLP_phi(inp) = [m, l_raw]``, ``l = l_min + (l_max - l_min)(tanh(l_raw) + 1)/2``.
    Shapes: ``inp (N, M, O + Z)`` -> ``mu, log_std (N, M, A)``; returns
    ``(mu, log_std, cache)``.
    """
    out, mlp_cache = mlp_apply(policy, inp, "none")  # (N, M, 2A)
    a_dim = out.shape[-1] // 2
    mu, raw = out[..., :a_dim], out[..., a_dim:]  # (N, M, A) each
    log_std, clamp_cache = clamp_log_std(raw, cfg.log_std_min, cfg.log_std_max)
    return mu, log_std, (mlp_cache, clamp_cache)


def policy_backward(
    d_mu: np.ndarray, d_log_std: np.ndarray, cache, out=None
) -> dict[str, np.ndarray]:
    """Parameter gradients of :func:`policy_forward` given ``d_mu, d_log_std (N, M, A)``.

    ``out``: views to write them into (see :func:`vm3ac_ref.nn.mlp_backward_partial`).
    """
    mlp_cache, clamp_cache = cache
    d_raw = clamp_log_std_backward(d_log_std, clamp_cache)  # (N, M, A)
    d_out = np.concatenate([d_mu, d_raw], axis=-1)  # (N, M, 2A)
    return mlp_backward_partial(d_out, mlp_cache, None, True, out)[1]


# -------------------------------------------------------------------- critics
def joint_actions(actions: np.ndarray) -> np.ndarray:
    """``[a^1, ..., a^N]`` per transition: ``(N, B, A) -> (B, N A)`` in agent order (D-68)."""
    n, b, a = actions.shape
    return actions.transpose(1, 0, 2).reshape(b, n * a)  # (B, N A)


def q_input(x: np.ndarray, obs: np.ndarray, actions: np.ndarray, centralized: bool) -> np.ndarray:
    """Critic input of every agent: ``[x, a^1..a^N]`` or, for I-SAC, ``[o^i, a^i]`` (D-68).

    Shapes: ``x (B, X)``, ``obs, actions (N, B, .)`` -> ``(B, X + N A)`` (one
    input shared by every agent's critics) or ``(N, B, O + A)``.
    """
    if centralized:
        return np.concatenate([x, joint_actions(actions)], axis=-1)  # (B, X + N A)
    return np.concatenate([obs, actions], axis=-1)  # (N, B, O + A)


def v_input(x: np.ndarray, obs: np.ndarray, centralized: bool) -> np.ndarray:
    """Value input ``x (B, X)`` (shared) or, for I-SAC, ``o^i (N, B, O)``."""
    return x if centralized else obs


def stack_input(inp: np.ndarray, n_nets: int) -> np.ndarray:
    """``(n_nets, B, I)`` input of a stack: a broadcast view of a shared ``(B, I)`` input,
    or ``n_nets / N`` copies of a per-agent ``(N, B, I)`` input (the twin critics)."""
    if inp.ndim == 2:
        return np.broadcast_to(inp, (n_nets, *inp.shape))  # (n_nets, B, I)
    reps = n_nets // inp.shape[0]
    return inp if reps == 1 else np.concatenate([inp] * reps, axis=0)  # (n_nets, B, I)


def scalar_forward(params: Mapping[str, np.ndarray], inp: np.ndarray):
    """A stack of scalar heads (Q or V): ``inp (n, B, I)`` -> ``(values (n, B), cache)``."""
    y, cache = mlp_apply(params, inp, "none")  # (n, B, 1)
    return y[..., 0], cache


def action_columns(dims: Dims, centralized: bool) -> np.ndarray:
    """Column indices of ``a^i`` in agent i's critic input, ``(N, A)`` ints (D-68)."""
    N, O, A, X = dims.n_agents, dims.obs_dim, dims.act_dim, dims.x_dim
    start = X + A * np.arange(N) if centralized else np.full(N, O)  # (N,)
    return start[:, None] + np.arange(A)[None, :]  # (N, A)


def actor_q_input(
    x: np.ndarray, obs: np.ndarray, a_own: np.ndarray, a_sg: np.ndarray, centralized: bool
) -> np.ndarray:
    """Critic input of eq:loss_actor_va: ``[x, sg(a^1).., a^i(phi^i), .., sg(a^N)]`` for critic i.

    Shapes: ``a_own, a_sg (N, B, A)`` -> ``(N, B, I)``; row ``i`` carries agent
    i's live action and the other agents' stop-gradient actions (derivations 1.5
    item 5).  I-SAC: ``[o^i, a^i]``.
    """
    if not centralized:
        return np.concatenate([obs, a_own], axis=-1)  # (N, B, O + A)
    n, b, a = a_own.shape
    joint = np.broadcast_to(a_sg.transpose(1, 0, 2), (n, b, n, a)).copy()  # (N, B, N, A)
    joint[np.arange(n), :, np.arange(n)] = a_own  # own slot of row i <- a^i
    x_n = np.broadcast_to(x, (n, *x.shape))  # (N, B, X)
    return np.concatenate([x_n, joint.reshape(n, b, n * a)], axis=-1)  # (N, B, X + N A)


# -------------------------------------------------------------- variational q
def partner_index(n_agents: int) -> np.ndarray:
    """``partners[i, m]``: the m-th partner ``j != i`` of agent i, ascending; ``(N, N-1)`` ints."""
    m = np.arange(n_agents - 1)[None, :]  # (1, N-1)
    i = np.arange(n_agents)[:, None]  # (N, 1)
    return m + (m >= i)  # (N, N-1)


def qxi_input(obs: np.ndarray, a_in: np.ndarray) -> np.ndarray:
    """Inputs ``[o^i, o^j, a^i, onehot_N(j)]`` of mu_xi^i for every pair (i, j != i) (D-69).

    The N-1 partners are stacked into the batch axis, partner-major:
    row ``m B + b`` of agent i is partner ``partners[i, m]``, sample b.
    Shapes: ``obs (N, B, O)``, ``a_in (N, B, A)`` -> ``(N, (N-1) B, 2 O + A + N)``.
    """
    n, b, o = obs.shape
    partners = partner_index(n)  # (N, N-1)
    o_i = np.broadcast_to(obs[:, None], (n, n - 1, b, o))  # (N, N-1, B, O)
    o_j = obs[partners]  # (N, N-1, B, O)
    a_i = np.broadcast_to(a_in[:, None], (n, n - 1, b, a_in.shape[-1]))  # (N, N-1, B, A)
    e_j = np.eye(n, dtype=obs.dtype)[partners]  # (N, N-1, N)
    e_j = np.broadcast_to(e_j[:, :, None], (n, n - 1, b, n))  # (N, N-1, B, N)
    inp = np.concatenate([o_i, o_j, a_i, e_j], axis=-1)  # (N, N-1, B, 2O + A + N)
    return inp.reshape(n, (n - 1) * b, inp.shape[-1])  # (N, (N-1) B, 2O + A + N)
