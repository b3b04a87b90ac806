"""The MI coefficient c of the deep and tabular code, pinned to literal values (issue 12 item 1).

Every other deep test reads ``c`` back from the code under test
(``cfg.mi_coefficient``), so a wrong coefficient passes them.  Here:

* literal values: ``c = beta / N`` for ``mi_coef="paper"`` (eq:practical_value,
  eq:loss_actor_va; D-61) and ``beta / (N - 1)`` for ``mi_coef="bound"``
  (erratum E1's correction), in ``VM3ACConfig`` and in ``tabular.Objective``;
* known-answer losses: one ``compute_gradients`` call on a hand-built 2-agent
  instance whose networks are constant functions (all weights zero, chosen
  output biases), so every quantity of the losses is a closed form of the
  noise.  The test recomputes ``V_hat``, the V loss and the actor loss with
  plain Python loops and ``math`` (no code of the package), with ``c`` written
  as the literal fraction of beta.  With N = 2 the two conventions differ by a
  factor 2, and the MI term is large (about -2 log(2 pi sigma^2) nats), so a
  coefficient off by any factor moves the losses far beyond rounding.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from tabular.evaluation import Objective
from vm3ac_ref.batch import Batch, Dims, Noise
from vm3ac_ref.config import VM3ACConfig
from vm3ac_ref.update import compute_gradients, init_state

# Same terms as the package, other summation order: a few ulps of values of order 10.
KNOWN_ANSWER_RTOL = 1e-12

BETA = 0.3
SIGMA_Q = 0.7
N_AGENTS, OBS_DIM, ACT_DIM, X_DIM, Z_DIM, B = 2, 1, 1, 2, 1, 3
# Output biases of the constant networks (hidden weights are zero, so ReLU(0) = 0).
POLICY_MEAN = (0.1, -0.25)  # m of pi^1, pi^2
POLICY_RAW_LOG_STD = (0.0, 0.4)  # l_raw; log_std = -5 + 3.5 (tanh(l_raw) + 1) (D-05)
QXI_PRE_TANH = (0.2, -0.3)  # mu_xi^i = tanh(b)
Q1_BIAS = (0.2, -0.4)  # Q^{i,1}
Q2_BIAS = (0.1, 0.3)  # Q^{i,2}
V_BIAS = (0.05, -0.15)  # V^i (the target V_bar keeps the random init: it enters only Q_hat)
EPS = ((0.3, -1.2, 0.8), (-0.5, 0.9, 2.0))  # eps[k][b], A = 1


# ---------------------------------------------------------------- literal values
@pytest.mark.parametrize("algo", ["vm3ac", "vm3ac-z0"])
@pytest.mark.parametrize(
    ("mi_coef", "n_agents", "expected"),
    [
        ("paper", 2, 0.6 / 2),
        ("paper", 3, 0.6 / 3),
        ("paper", 4, 0.6 / 4),
        ("bound", 2, 0.6 / 1),
        ("bound", 3, 0.6 / 2),
        ("bound", 4, 0.6 / 3),
    ],
)
def test_deep_mi_coefficient_is_beta_over_n_or_over_n_minus_one(algo, mi_coef, n_agents, expected):
    cfg = VM3ACConfig(algo=algo, beta=0.6, mi_coef=mi_coef)
    assert cfg.mi_coefficient(n_agents) == pytest.approx(expected, rel=1e-15, abs=0.0)


@pytest.mark.parametrize("algo", ["ma-sac", "ma-ac", "i-sac"])
def test_deep_mi_coefficient_is_zero_without_the_log_q_terms(algo):
    assert VM3ACConfig(algo=algo, beta=0.6).mi_coefficient(3) == 0.0


@pytest.mark.parametrize(
    ("mi_coef", "n_agents", "expected"),
    [("paper", 2, 0.5), ("paper", 3, 1.5 / 3), ("bound", 2, 1.5), ("bound", 3, 0.75)],
)
def test_tabular_log_q_weight_is_beta_over_n_or_over_n_minus_one(mi_coef, n_agents, expected):
    beta = 1.0 if (mi_coef, n_agents) == ("paper", 2) else 1.5
    got = Objective(beta, mi_coef=mi_coef).log_q_weight(n_agents)
    assert got == pytest.approx(expected, rel=1e-15, abs=0.0)


# ---------------------------------------------------------- known-answer losses
def _constant_instance(mi_coef: str):
    """State, batch and noise of the hand-built 2-agent instance (constant networks)."""
    cfg = VM3ACConfig(
        beta=BETA, z_dim=Z_DIM, hidden=(4,), batch_size=B, sigma_q=SIGMA_Q, mi_coef=mi_coef
    )
    dims = Dims(N_AGENTS, OBS_DIM, ACT_DIM, X_DIM)
    state = init_state(np.random.default_rng(0), dims, cfg)
    actor, critic = state.params["actor"], state.params["critic"]
    actor.flat[:] = 0.0
    critic.flat[:] = 0.0
    for i in range(N_AGENTS):
        actor["policy/b1"][i, 0, :] = (POLICY_MEAN[i], POLICY_RAW_LOG_STD[i])
        actor["qxi/b1"][i, 0, 0] = QXI_PRE_TANH[i]
        critic["q/b1"][i, 0, 0] = Q1_BIAS[i]
        critic["q/b1"][N_AGENTS + i, 0, 0] = Q2_BIAS[i]
        critic["v/b1"][i, 0, 0] = V_BIAS[i]
    rng = np.random.default_rng(1)
    batch = Batch(
        x=rng.standard_normal((B, X_DIM)),
        obs=rng.standard_normal((N_AGENTS, B, OBS_DIM)),
        actions=rng.uniform(-1.0, 1.0, (N_AGENTS, B, ACT_DIM)),
        rewards=rng.standard_normal((N_AGENTS, B)),
        x_next=rng.standard_normal((B, X_DIM)),
        obs_next=rng.standard_normal((N_AGENTS, B, OBS_DIM)),
        terminated=np.zeros(B),
    )
    noise = Noise(
        z=rng.standard_normal((B, Z_DIM)),
        eps=np.array(EPS, dtype=np.float64)[:, :, None],
        z_extra=np.zeros((0, B, Z_DIM)),
    )
    return state, batch, noise, cfg, dims


def _hand_losses(c: float):
    """``V_hat``, the V loss and the actor loss of the instance, by plain loops and ``math``."""
    log_std = [-5.0 + 3.5 * (math.tanh(r) + 1.0) for r in POLICY_RAW_LOG_STD]
    mu_xi = [math.tanh(b) for b in QXI_PRE_TANH]
    half_log = 0.5 * math.log(2.0 * math.pi)
    v_hat = [[0.0] * B for _ in range(N_AGENTS)]
    actor = [0.0] * N_AGENTS
    loss_v = [0.0] * N_AGENTS
    for b in range(B):
        a, log_pi = [], []
        for k in range(N_AGENTS):
            u = POLICY_MEAN[k] + math.exp(log_std[k]) * EPS[k][b]
            a.append(math.tanh(u))
            # tanh-squashed Gaussian: log N(u; m, s) - log(1 - tanh(u)^2)
            log_pi.append(-0.5 * EPS[k][b] ** 2 - log_std[k] - half_log - math.log(1 - a[k] ** 2))
        for i in range(N_AGENTS):
            j = 1 - i
            # log q(a^j | a^i): agent i's net; log q(a^i | a^j): agent j's net (E11)
            lam_ji = -((a[j] - mu_xi[i]) ** 2) / (2 * SIGMA_Q**2) - math.log(
                math.sqrt(2 * math.pi) * SIGMA_Q
            )
            lam_ij = -((a[i] - mu_xi[j]) ** 2) / (2 * SIGMA_Q**2) - math.log(
                math.sqrt(2 * math.pi) * SIGMA_Q
            )
            mi = lam_ij + lam_ji
            v_hat[i][b] = min(Q1_BIAS[i], Q2_BIAS[i]) - BETA * log_pi[i] + c * mi
            actor[i] += (-Q1_BIAS[i] + BETA * log_pi[i] - c * mi) / B
            loss_v[i] += 0.5 * (V_BIAS[i] - v_hat[i][b]) ** 2 / B
    return np.array(v_hat), np.array(loss_v), np.array(actor)


@pytest.mark.parametrize(("mi_coef", "c"), [("paper", BETA / 2), ("bound", BETA / 1)])
def test_known_answer_losses_on_a_constant_two_agent_instance(mi_coef, c):
    state, batch, noise, cfg, dims = _constant_instance(mi_coef)
    _, losses = compute_gradients(state, batch, noise, cfg, dims)
    v_hat, loss_v, loss_actor = _hand_losses(c)
    np.testing.assert_allclose(losses["v_hat"], v_hat, rtol=KNOWN_ANSWER_RTOL)
    np.testing.assert_allclose(losses["loss_v"], loss_v, rtol=KNOWN_ANSWER_RTOL)
    np.testing.assert_allclose(losses["loss_actor"], loss_actor, rtol=KNOWN_ANSWER_RTOL)


def test_known_answer_instance_separates_the_two_coefficients():
    """The instance is not blind to c: the two conventions' targets differ by far more than tol."""
    v_paper, _, a_paper = _hand_losses(BETA / 2)
    v_bound, _, a_bound = _hand_losses(BETA)
    assert np.min(np.abs(v_paper - v_bound)) > 0.1
    assert np.min(np.abs(a_paper - a_bound)) > 0.1
