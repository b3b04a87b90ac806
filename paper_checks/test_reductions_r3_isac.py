"""R3 (Sec. 5, derivations Sec. 6): MA-SAC with decentralized critics is I-SAC.

I-SAC's critics are ``Q^i(o^i, a^i)``, ``V^i(o^i)`` with the target on
``o'^i``.  Embed them in MA-SAC's centralized critics on ``x = (o^1, .., o^N)``
(D-68): copy the weights on ``o^i`` and ``a^i`` and set the first-layer
weights on ``(o^{-i}, a^{-i})`` to zero.  Then every loss value and the
gradients of every shared weight are identical; the zeroed weights do receive
a gradient, so the equality holds for one step unless they are masked.
"""

from __future__ import annotations

import numpy as np

from tests.test_losses import cfg_small, make_problem
from vm3ac_ref.update import TrainState, compute_gradients, init_state

SUM_ORDER_ATOL = 1e-12  # zero weights add exact zeros; other summation order only


def _embed(isac: TrainState, cen: TrainState, dims) -> tuple[TrainState, dict]:
    """Centralized critic/target buffers carrying the I-SAC weights; returns the row maps."""
    N, O, A, X = dims.n_agents, dims.obs_dim, dims.act_dim, dims.x_dim
    obs_rows = [np.arange(i * O, (i + 1) * O) for i in range(N)]  # o^i inside x
    act_rows = [X + np.arange(i * A, (i + 1) * A) for i in range(N)]  # a^i after x
    critic, target = cen.params["critic"].copy(), cen.target.copy()
    for buf, src in ((critic, isac.params["critic"]), (target, isac.target)):
        for name in buf.names():
            if not name.endswith("/W0"):
                buf[name][...] = src[name]
        buf["v/W0"][...] = 0.0
        for i in range(N):
            buf["v/W0"][i, obs_rows[i]] = src["v/W0"][i]
    critic["q/W0"][...] = 0.0
    for k in range(2 * N):
        i = k % N
        critic["q/W0"][k, obs_rows[i]] = isac.params["critic"]["q/W0"][k, :O]
        critic["q/W0"][k, act_rows[i]] = isac.params["critic"]["q/W0"][k, O:]
    state = TrainState({"actor": isac.params["actor"], "critic": critic}, target, cen.adam, 0)
    return state, {"obs": obs_rows, "act": act_rows}


def test_centralized_critics_blind_to_other_agents_reproduce_isac_losses_and_gradients():
    cfg_i, cfg_c = cfg_small(algo="i-sac"), cfg_small(algo="ma-sac")
    dims, isac, batch, noise = make_problem(cfg_i, 31)
    cen, rows = _embed(isac, init_state(np.random.default_rng(0), dims, cfg_c), dims)
    g_i, l_i = compute_gradients(isac, batch, noise, cfg_i, dims)
    g_c, l_c = compute_gradients(cen, batch, noise, cfg_c, dims)
    for k in ("loss_actor", "loss_v", "loss_q", "v_hat", "q_hat"):
        np.testing.assert_allclose(l_c[k], l_i[k], rtol=0, atol=SUM_ORDER_ATOL, err_msg=k)
    np.testing.assert_allclose(g_c["actor"].flat, g_i["actor"].flat, rtol=0, atol=SUM_ORDER_ATOL)
    gi, gc = g_i["critic"], g_c["critic"]
    for name in gi.names():
        if not name.endswith("/W0"):
            np.testing.assert_allclose(
                gc[name], gi[name], rtol=0, atol=SUM_ORDER_ATOL, err_msg=name
            )
    O, N = dims.obs_dim, dims.n_agents
    for k in range(2 * N):
        i = k % N
        np.testing.assert_allclose(
            gc["q/W0"][k, rows["obs"][i]], gi["q/W0"][k, :O], atol=SUM_ORDER_ATOL
        )
        np.testing.assert_allclose(
            gc["q/W0"][k, rows["act"][i]], gi["q/W0"][k, O:], atol=SUM_ORDER_ATOL
        )
        others = np.setdiff1d(np.arange(gc["q/W0"].shape[1]), np.r_[rows["obs"][i], rows["act"][i]])
        assert np.abs(gc["q/W0"][k, others]).max() > 1e-6  # the zeroed weights do get a gradient
    for i in range(N):
        np.testing.assert_allclose(
            gc["v/W0"][i, rows["obs"][i]], gi["v/W0"][i], atol=SUM_ORDER_ATOL
        )
