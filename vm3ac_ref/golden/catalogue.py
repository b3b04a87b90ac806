"""The kind catalogue: every tensor kind of a trace, per algorithm family (D-137, D-170).

Data only (numpy is not even needed): per family (VM3-AC and its
reductions, MADDPG, MAVEN) the kinds of a gradient step and of an
environment step, each as ``(dims, meaning, equation)``, the networks and
target networks of its buffers, and the equation of each parameter-shaped
kind.  :mod:`vm3ac_ref.golden.record` fills traces with these kinds;
docs/golden-format.md lists every one of them (a test checks it).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

KindDoc = tuple[tuple[str, ...], str, str]  # (dims, meaning, equation)

# ------------------------------------------------------- VM3-AC, reductions
# VM3-AC and its reductions (format 1.0; every name, meaning and order unchanged).
_NETS = {
    "policy": "policy MLP_phi^i([o^i, z]) -> [m, l_raw] of every agent (D-67)",
    "qxi": "variational mean net mu_xi^i([o^i, o^j, a^i, onehot_N(j)]), tanh head (D-69)",
    "q": "twin critics Q^{i,k}, network (k-1) N + i of the stack (D-68)",
    "v": "value nets V_psi^i",
}
_STACK_DIM = {"policy": "N", "qxi": "N", "q": "2N", "v": "N"}

_STEP_KINDS: dict[str, tuple[tuple[str, ...], str, str]] = {
    "batch/x": (("B", "X"), "critic input x_t", "Algorithm 1 (minibatch of D)"),
    "batch/obs": (("N", "B", "O"), "observations o^i_t", "Algorithm 1 (minibatch of D)"),
    "batch/actions": (("N", "B", "A"), "buffer actions a^i_t", "eq:loss_critic1 (Sec. 4.1)"),
    "batch/rewards": (("N", "B"), "rewards r^i_t", "eq:loss_critic2 (Sec. 4.1)"),
    "batch/x_next": (("B", "X"), "x_{t+1}", "eq:loss_critic2 (Sec. 4.1)"),
    "batch/obs_next": (("N", "B", "O"), "o^i_{t+1} (I-SAC's V_bar input)", "eq:loss_critic2"),
    "batch/terminated": (("B",), "d_t: 1 real end, 0 otherwise", "eq:loss_critic2, D-76"),
    "noise/z": (("B", "Z"), "shared latent z_b ~ N(0, I)", "eq:monte_policy (Sec. 4.1)"),
    "noise/eps": (("N", "B", "A"), "policy noise eps^i_b ~ N(0, I)", "Sec. 4.1 (reparam.)"),
    "noise/z_extra": (("L-1", "B", "Z"), "latents z^2..z^L of the nce estimator", "D-62"),
    "actor/mu": (("N", "L", "B", "A"), "policy mean m at [o^i, z^l]", "derivations 1.4 item 2"),
    "actor/log_std": (("N", "L", "B", "A"), "clamped log-std l at [o^i, z^l]", "D-05"),
    "actor/u": (("N", "B", "A"), "pre-tanh u = m + exp(l) eps (generating z)", "Sec. 4.1"),
    "actor/actions": (("N", "B", "A"), "fresh actions a~ = tanh(u)", "Sec. 4.1"),
    "actor/log_pi": (("N", "B"), "log pi^i(a~^i | o^i) estimate", "eq:monte_policy, D-62"),
    "actor/q1": (("N", "B"), "Q^{i,1}(x, a~)", "eq:loss_actor_va, eq:practical_value"),
    "actor/q2": (("N", "B"), "Q^{i,2}(x, a~)", "eq:practical_value (Q_min)"),
    "actor/qxi_mean": (("N", "N-1", "B", "A"), "mu^{i->j} at a~^i", "Sec. 4 (q_xi)"),
    "actor/log_q_b": (("N", "N-1", "B"), "term (b) lambda^{j|i}", "eq:qxiiij (b)"),
    "actor/log_q_a": (("N", "N-1", "B"), "term (a) lambda^{i|j} (net xi^j)", "eq:qxiiij (a)"),
    "actor/mi": (("N", "B"), "M^i = sum_j lambda^{i|j} + lambda^{j|i}", "eq:practical_value"),
    "loss/actor": (("N",), "actor + variational loss of agent i", "eq:loss_actor_va"),
    "value/v_hat": (("N", "B"), "V target V_hat^i (a constant)", "eq:practical_value"),
    "value/v": (("N", "B"), "V_psi^i(x)", "eq:practical_value"),
    "loss/v": (("N",), "value loss of agent i", "eq:practical_value (Sec. 4.1)"),
    "critic/v_bar_next": (("N", "B"), "target value V_psibar^i(x')", "eq:loss_critic2"),
    "critic/q_hat": (("N", "B"), "Q target r + gamma (1 - d) V_bar(x')", "eq:loss_critic2"),
    "critic/q": (("C", "N", "B"), "Q^{i,k}(x, a) at buffer actions", "eq:loss_critic1"),
    "loss/q": (("C", "N"), "critic loss of Q^{i,k}", "eq:loss_critic1 (Sec. 4.1)"),
}
_EQUATIONS = {
    "before": "D-03 (initialisation), then the previous step's after",
    "after": "Adam (D-04); target: Polyak average (Algorithm 1, D-63)",
    "grad": "d loss / d parameter: eq:loss_actor_va (actor), "
    "eq:practical_value + eq:loss_critic1 (critic)",
    "adam": "Adam, Kingma & Ba with bias correction (D-04)",
}
_VM3AC_TARGET_NETS = {"v": "target value nets V_psibar^i"}

# MADDPG (format 1.1, D-170): Lowe et al. 2017, Sec. 4.1; docs/baselines.md steps 1-4.
_LOWE = "Lowe et al. 2017 Sec. 4.1"
_MADDPG_NETS = {
    "policy": ("N", "policy MLP_phi^i(o^i) -> pre-tanh action, mu^i = tanh(.) (D-110)"),
    "q": ("N", "critic Q^i([x, a^1, ..., a^N]), linear head (D-110)"),
}
_MADDPG_TARGET_NETS = {"policy": "target policies mu'^i", "q": "target critics Q'^i"}
_MADDPG_KINDS: dict[str, tuple[tuple[str, ...], str, str]] = {
    "batch/x": (("B", "X"), "critic input x_t", f"{_LOWE} (minibatch of D)"),
    "batch/obs": (("N", "B", "O"), "observations o^i_t (policy input)", f"{_LOWE} (actor loss)"),
    "batch/actions": (("N", "B", "A"), "buffer actions a^i_t", f"{_LOWE} (critic loss), D-113"),
    "batch/rewards": (("N", "B"), "rewards r^i_t", f"{_LOWE} (critic target y)"),
    "batch/x_next": (("B", "X"), "x_{t+1}, input of Q'", f"{_LOWE} (critic target y)"),
    "batch/obs_next": (("N", "B", "O"), "o^i_{t+1}, input of mu'", f"{_LOWE} (critic target y)"),
    "batch/terminated": (("B",), "d_t: 1 real end, 0 otherwise", "critic target y, D-76"),
    "target/actions_next": (("N", "B", "A"), "target actions mu'^i(o'^i)", "critic target, D-112"),
    "target/q_next": (("N", "B"), "Q'^i(x', mu'^1(o'^1), .., mu'^N(o'^N))", "critic target, D-112"),
    "critic/y": (("N", "B"), "y^i = r^i + gamma (1 - d) Q'^i (a constant)", f"{_LOWE}, D-112"),
    "critic/q": (("N", "B"), "Q^i(x, a^1, .., a^N) at the buffer actions", f"{_LOWE} critic loss"),
    "loss/q": (("N",), "critic loss mean_b (Q^i - y^i)^2 / 2", f"{_LOWE} critic loss, D-114"),
    "actor/pre": (("N", "B", "A"), "pre-tanh policy output MLP_phi^i(o^i)", "D-110, D-114"),
    "actor/mu": (("N", "B", "A"), "policy actions mu^i(o^i) = tanh(pre)", f"{_LOWE}"),
    "actor/q": (("N", "B"), "Q^i(x, a^1, .., mu^i(o^i), .., a^N)", f"{_LOWE} actor loss, D-113"),
    "loss/actor": (("N",), "-mean_b Q^i(.., mu^i, ..) + policy_reg mean(pre^2)", f"{_LOWE}, D-114"),
}
_MADDPG_EQUATIONS = {
    "before": _EQUATIONS["before"],
    "after": "Adam (D-04); target: Polyak average of mu' and Q' (D-115)",
    "grad": f"d loss / d parameter: actor loss (actor), critic loss (critic) of {_LOWE}",
    "adam": _EQUATIONS["adam"],
}

# Continuous-action MAVEN (format 1.1, D-171): Appendix F as ported in docs/baselines.md.
_MAVEN_NETS = {
    "policy": ("N", "policy MLP_phi^i([o^i, onehot_K(z)]) -> [m, l_raw] (D-118, D-123)"),
    "disc": ("1", "discriminator MLP_upsilon([x, a^1, .., a^N]) -> K logits (D-121)"),
    "q": ("2N", "twin critics Q^{i,k}([x, a, onehot_K(z)]), network (k-1) N + i (D-120)"),
    "v": ("N", "value nets V^i([x, onehot_K(z)]) (D-120)"),
    "zpol": ("1", "latent policy MLP_omega(x_0) -> K logits (D-119)"),
}
_MAVEN_TARGET_NETS = {"v": "target value nets V_bar^i([x, onehot_K(z)])"}
_MAVEN_KINDS: dict[str, tuple[tuple[str, ...], str, str]] = {
    "batch/x": (("B", "X"), "critic input x_t", "Algorithm 1 (minibatch of D)"),
    "batch/obs": (("N", "B", "O"), "observations o^i_t", "Algorithm 1 (minibatch of D)"),
    "batch/actions": (("N", "B", "A"), "buffer actions a^i_t", "eq:loss_critic1 (Sec. 4.1)"),
    "batch/rewards": (("N", "B"), "rewards r^i_t", "eq:loss_critic2 (Sec. 4.1)"),
    "batch/x_next": (("B", "X"), "x_{t+1}", "eq:loss_critic2 (Sec. 4.1)"),
    "batch/obs_next": (("N", "B", "O"), "o^i_{t+1} (unused by MAVEN's step)", "Algorithm 1"),
    "batch/terminated": (("B",), "d_t: 1 real end, 0 otherwise", "eq:loss_critic2, D-76"),
    "batch/latent": (("B",), "episode latent z_b in [0, K) (int64)", "D-118, D-143"),
    "noise/eps": (("N", "B", "A"), "policy noise eps^i_b ~ N(0, I)", "D-125 (reparam.)"),
    "actor/z": (("B", "Z"), "onehot_K(z_b), the latent input of every net", "D-118"),
    "actor/mu": (
        ("N", "B", "A"),
        "policy mean m at [o^i, onehot(z)]",
        "derivations 1.4 item 2, D-123",
    ),
    "actor/log_std": (("N", "B", "A"), "clamped log-std l at [o^i, onehot(z)]", "D-05"),
    "actor/u": (("N", "B", "A"), "pre-tanh u = m + exp(l) eps", "Sec. 4.1 (reparam.)"),
    "actor/actions": (("N", "B", "A"), "fresh same-z actions a~ = tanh(u)", "D-123"),
    "actor/log_pi": (("N", "B"), "log pi^i(a~^i | o^i, z)", "eq:monte_policy (L = 1), D-123"),
    "actor/q1": (("N", "B"), "Q^{i,1}(x, a~, z)", "eq:loss_actor_va, eq:practical_value"),
    "actor/q2": (("N", "B"), "Q^{i,2}(x, a~, z)", "eq:practical_value (Q_min)"),
    "disc/log_probs": (("B", "Z"), "log q_upsilon(k | x, a~) for every k", "D-121 (log-softmax)"),
    "disc/log_q": (("B",), "log q_upsilon(z_b | x_b, a~_b) at the stored z", "D-121"),
    "loss/actor": (("N",), "L^i = mean_b [-Q^{i,1} + beta log pi^i]", "eq:loss_actor_va, D-123"),
    "loss/mi": ((), "L_MI = -mean_b log q_upsilon(z_b | x_b, a~_b)", "D-121"),
    "value/v_hat": (("N", "B"), "V_hat^i = min_k Q^{i,k} - beta log pi^i", "eq:practical_value"),
    "value/v": (("N", "B"), "V^i(x, z)", "eq:practical_value, D-120"),
    "loss/v": (("N",), "value loss of agent i", "eq:practical_value (Sec. 4.1)"),
    "critic/v_bar_next": (("N", "B"), "target value V_bar^i(x', z)", "eq:loss_critic2, D-128"),
    "critic/q_hat": (("N", "B"), "Q target r + gamma (1 - d) V_bar(x', z)", "eq:loss_critic2"),
    "critic/q": (("C", "N", "B"), "Q^{i,k}(x, a, z) at buffer actions", "eq:loss_critic1"),
    "loss/q": (("C", "N"), "critic loss of Q^{i,k}", "eq:loss_critic1 (Sec. 4.1)"),
}
_MAVEN_EQUATIONS = {
    "before": _EQUATIONS["before"],
    "after": "Adam (D-04) on actor, critic; V_bar: Polyak (D-63); latent: unchanged (D-127)",
    "grad": "d loss / d parameter: sum_i L^i + lambda_MI L_MI (actor: policy, disc; D-121), "
    "eq:practical_value + eq:loss_critic1 (critic)",
    "adam": _EQUATIONS["adam"],
}

# ------------------------------------------------------------- train mode
_ENV_KINDS: dict[str, tuple[tuple[str, ...], str, str]] = {
    "reset_seed": ((), "seed of env.reset at this episode start", "D-94 (env stream)"),
    "explore/uniform": (("N", "A"), "warm-up action a_t ~ U(-1, 1)", "D-64"),
    "explore/z": (("1", "Z"), "acting latent z_t ~ N(0, I)", "Algorithm 1"),
    "explore/eps": (("N", "1", "A"), "acting policy noise eps_t", "Algorithm 1"),
    "x": (("X",), "x_t", "Algorithm 1 (stored transition)"),
    "obs": (("N", "O"), "o^i_t, the observation acted on", "Algorithm 1"),
    "action": (("N", "A"), "a_t as executed, in [-1, 1]", "Algorithm 1"),
    "reward": (("N",), "r^i_t", "Algorithm 1"),
    "x_next": (("X",), "x_{t+1}", "Algorithm 1"),
    "obs_next": (("N", "O"), "o^i_{t+1}", "Algorithm 1"),
    "terminated": ((), "1.0 for a real end", "D-76"),
    "truncated": ((), "1 for a time-limit end (bootstraps)", "D-76"),
}
REPLAY_KINDS = {
    "replay/indices": (("B",), "buffer slots of the minibatch", "D-91"),
    "replay/env_step": ((), "environment steps taken before this update", "D-64"),
}
# MADDPG: no acting latent; eps is the Gaussian exploration noise (D-111).
_MADDPG_ENV_KINDS = {k: v for k, v in _ENV_KINDS.items() if k != "explore/z"}
_MADDPG_ENV_KINDS["explore/eps"] = (
    ("N", "1", "A"),
    "exploration noise eps_t: a_t = clip(mu(o_t) + explore_sigma eps_t, -1, 1)",
    "D-111",
)
# MAVEN: the episode latent at each episode start; z_t is its one-hot (nothing drawn).
_MAVEN_ENV_KINDS = {"reset_seed": _ENV_KINDS["reset_seed"]}
_MAVEN_ENV_KINDS["episode/latent"] = ((), "episode latent k ~ p(z | x_0) (int64)", "D-119, D-125")
_MAVEN_ENV_KINDS |= {k: v for k, v in _ENV_KINDS.items() if k != "reset_seed"}
_MAVEN_ENV_KINDS["explore/z"] = (("1", "Z"), "onehot_K(k), the episode latent as input", "D-142")
# MAVEN with a learned latent policy: the REINFORCE step at an episode end (D-172).
_LATENT_STEP_KINDS = {
    "latent_step/x0": (("X",), "x_0 of the episode that ended", "D-119 (input of p_omega)"),
    "latent_step/latent": ((), "its latent k (int64)", "D-119"),
    "latent_step/return": ((), "R = mean over agents of the undiscounted return", "D-92, D-119"),
    "latent_step/probs": (("Z",), "p_omega(. | x_0) before the step", "D-119 (softmax)"),
    "latent_step/loss": ((), "-R log p_omega(k | x_0) - eta H(p_omega(. | x_0))", "D-119"),
}
_MAVEN_ENV_KINDS |= _LATENT_STEP_KINDS
LATENT_STEP_EQUATIONS = {
    "before": "the latest update's or latent step's after",
    "after": "Adam (D-04) on the REINFORCE gradient (D-119, D-127)",
    "grad": "d latent_step/loss / d omega (D-119)",
    "adam": _EQUATIONS["adam"],
}


@dataclass(frozen=True)
class Family:
    """What the traces of one algorithm family record (D-170).

    Attributes
    ----------
    name : str
        ``"vm3ac"`` (VM3-AC and its reductions), ``"maddpg"`` or ``"maven"``.
    format_version : str
        The lowest format version that defines every kind of the family.
    step_kinds, env_kinds : Mapping
        Kind -> ``(dims, meaning, equation)`` of a gradient step and of an
        environment step (train mode); a kind outside ``env_kinds`` is not
        recorded.
    nets, target_nets : Mapping
        Net -> ``(stack token, description)``; target net -> description.
    equations : Mapping
        ``before``, ``after``, ``grad``, ``adam``: the equation of each
        parameter-shaped kind.
    noise_fields : tuple of str
        The fields of the noise the step uses (recorded as ``noise/*``).
    """

    name: str
    format_version: str
    step_kinds: Mapping[str, KindDoc]
    env_kinds: Mapping[str, KindDoc]
    nets: Mapping[str, tuple[str, str]]
    target_nets: Mapping[str, str]
    equations: Mapping[str, str]
    noise_fields: tuple[str, ...]


def param_doc(family: Family, buf: str, name: str, what: str, equation: str) -> KindDoc:
    """``(dims, meaning, equation)`` of the parameter-shaped tensor ``name`` of ``buf``."""
    net, tensor = name.split("/")
    layer = int(tensor[1:])
    dims = (family.nets[net][0], f"in{layer}" if tensor[0] == "W" else "1", f"out{layer}")
    part = "weight (y = x W + b)" if tensor[0] == "W" else "bias"
    who = family.target_nets[net] if buf == "target" else family.nets[net][1]
    return dims, f"{what}: {who}, layer {layer} {part}", equation


VM3AC = Family(
    name="vm3ac",
    format_version="1.0",  # D-170: unchanged since 1.0, so VM3-AC traces stay byte-identical
    step_kinds=_STEP_KINDS,
    env_kinds=_ENV_KINDS,
    nets={k: (_STACK_DIM[k], v) for k, v in _NETS.items()},
    target_nets=_VM3AC_TARGET_NETS,
    equations=_EQUATIONS,
    noise_fields=("z", "eps", "z_extra"),
)
MADDPG = Family(
    name="maddpg",
    format_version="1.1",
    step_kinds=_MADDPG_KINDS,
    env_kinds=_MADDPG_ENV_KINDS,
    nets=_MADDPG_NETS,
    target_nets=_MADDPG_TARGET_NETS,
    equations=_MADDPG_EQUATIONS,
    noise_fields=(),  # D-117: the step draws nothing
)
MAVEN = Family(
    name="maven",
    format_version="1.2",  # D-190: config.algo.n_latents is now n_categories (issue 11 item 7)
    step_kinds=_MAVEN_KINDS,
    env_kinds=_MAVEN_ENV_KINDS,
    nets=_MAVEN_NETS,
    target_nets=_MAVEN_TARGET_NETS,
    equations=_MAVEN_EQUATIONS,
    noise_fields=("eps",),  # D-125: z is data (batch/latent); z, z_extra are empty
)
FAMILIES: dict[str, Family] = {f.name: f for f in (VM3AC, MADDPG, MAVEN)}


# ----------------------------------------------------- the trace catalogue
@dataclass(frozen=True)
class CatalogueTrace:
    """A named export of the conformance catalogue (D-235): what a port is checked against.

    ``vm3ac golden export --out STEM --dtype float64|float32`` followed by
    :meth:`argv` writes it (each in both dtypes; seed 0).  ``purpose`` says
    what the trace is for: the catches it makes reliable and the settings
    that make them so (docs/golden-format.md Sec. 8, "What compare catches").
    """

    name: str
    algo: str
    mode: str  # "update" (steps = K) or "train" (steps = environment steps)
    steps: int
    sets: tuple[tuple[str, str], ...]
    purpose: str
    env: str = "cn3"

    def argv(self) -> list[str]:
        """The arguments of ``vm3ac golden export`` after ``--out`` and ``--dtype``."""
        count = ["--steps", str(self.steps)] if self.mode == "update" else [
            "--env-steps", str(self.steps)]  # fmt: skip
        sets = ["--set", *(f"{k}={v}" for k, v in self.sets)] if self.sets else []
        return ["--env", self.env, "--algo", self.algo, "--mode", self.mode, *count, *sets]


_SMALL = {"hidden": "16,16", "batch_size": "8"}
_ONE_LAYER = {"hidden": "16", "batch_size": "8"}  # long traces: fewer tensors per update
_MADDPG = {"policy_reg": "0.3"}  # D-114's penalty exercised (0 by default: a blind spot)
_MAVEN = {"latent_policy": "learned", "mi_weight": "0.7", "n_categories": "3"}
_LOOP = {"warmup_steps": "12"}


def _entry(name: str, algo: str, mode: str, steps: int, sets: dict, purpose: str):
    return CatalogueTrace(name, algo, mode, steps, tuple(sets.items()), purpose)


CATALOGUE: dict[str, CatalogueTrace] = {
    t.name: t
    for t in (
        _entry("vm3ac", "vm3ac", "update", 3, _SMALL,
               "the quick start: every VM3-AC kind; V_bar differs from V from update 1 on"),
        _entry("vm3ac-nce", "vm3ac", "update", 3,
               _SMALL | {"entropy_estimator": "nce", "n_latent_samples": "3", "actor_q": "min",
                         "mi_coef": "bound"},
               "the options: nce log pi over L = 3 latents, min critic, bound coefficient"),
        _entry("i-sac", "i-sac", "update", 3, _SMALL, "decentralized critics [o^i, a^i]"),
        _entry("vm3ac-z0", "vm3ac-z0", "update", 3, _SMALL, "the latent ablation, dim(z) = 0"),
        _entry("vm3ac-saturated", "vm3ac", "update", 2,
               _SMALL | {"log_std_min": "0", "log_std_max": "1"},
               "wide policies (std >= 1): tanh saturates, so the 1e-6 log-det shortcut fails "
               "in float32 with margin"),
        _entry("vm3ac-train", "vm3ac", "train", 300, _SMALL | {"warmup_steps": "50"},
               "VM3-AC's longest: 251 updates of the real loop, the target's Polyak "
               "roundings accumulating over more than 1 / tau updates"),
        _entry("vm3ac-train-episode", "vm3ac", "train", 110,
               _ONE_LAYER | {"warmup_steps": "40", "target_update": "per_episode"},
               "per-episode target: two episode ends between recorded updates"),
        _entry("maddpg", "maddpg", "update", 300, _ONE_LAYER | _MADDPG,
               "the longest: MADDPG over 300 updates; policy_reg > 0; targets differ from "
               "the online nets from update 1 on"),
        _entry("maddpg-train-episode", "maddpg", "train", 60,
               _SMALL | _MADDPG | _LOOP | {"target_update": "per_episode"},
               "MADDPG's loop: exploration noise, per-episode targets"),
        _entry("maven", "maven", "update", 3, _SMALL | _MAVEN,
               "every MAVEN kind, with the learned latent policy's buffer"),
        _entry("maven-train", "maven", "train", 60, _SMALL | _MAVEN | _LOOP,
               "MAVEN's loop: episode latents and the REINFORCE step at an episode end"),
    )
}  # fmt: skip
