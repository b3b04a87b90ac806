"""Typed records of what an update step computed (issue 11 item 3).

The losses and every algorithm's ``compute_gradients`` return their
intermediates in these frozen dataclasses, fields in computation order, so a
golden trace (or any observer) records what the update actually used: the
records hold references to the arrays the step computed, never copies or
recomputations.  Shapes: B batch, N agents, A action, L latents per
transition, K MAVEN's latent categories.  NumPy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class Record:
    """Base of the typed, immutable records of what an update step computed.

    A record is a frozen dataclass whose fields are in computation order;
    ``record[name]`` reads the field (or property) ``name``, so code written
    against the former dict of losses reads on.  Records hold references to
    the arrays the step computed (no copies, no recomputation).
    """

    def __getitem__(self, name: str):
        if not isinstance(name, str) or name.startswith("_") or not hasattr(self, name):
            raise KeyError(name)
        return getattr(self, name)


# ------------------------------------------------------------------ VM3-AC
@dataclass(frozen=True)
class ActorConstants:
    """The stop-gradient inputs of eq:loss_actor_va (derivations 1.4 item 7, 1.5 item 5).

    Attributes
    ----------
    a_sg : (N, B, A)
        ``sg(a~)``: the other agents' actions inside agent i's critic and the
        predicted actions of term (b).
    lam_a : (N, N-1, B)
        Term (a) ``lambda^{i|j}`` per agent and partner (a value, never a gradient).
    """

    a_sg: np.ndarray
    lam_a: np.ndarray


@dataclass(frozen=True)
class ActorRecord:
    """What the actor pass of eq:loss_actor_va computed, in computation order (D-70).

    Its fresh-sample quantities are reused by the V target; golden traces
    record them as they are (no recomputation).

    Attributes
    ----------
    mu, log_std : (N, L, B, A)
        Policy heads ``m, l`` at ``[o^i, z^l]`` for every latent, the generating z first.
    u : (N, B, A)
        ``m + exp(l) eps`` at the generating z (pre-tanh).
    actions : (N, B, A)
        ``a~ = tanh(u)``.
    log_pi : (N, B)
        The estimate of ``log pi^i(a~^i | o^i)`` (eq:monte_policy).
    q1, q2 : (N, B)
        Both critics at the actor's input (= ``(x, a~)`` when no constants were given).
    qxi_mean : (N, N-1, B, A) or None
        ``mu_xi^i`` for every partner (``None`` unless ``cfg.uses_mi``).
    lam : (N, N-1, B)
        Term (b) values ``lambda^{j|i}`` (zeros unless ``cfg.uses_mi``).
    mi : (N, B)
        ``M^i``.
    const : ActorConstants
        The stop-gradient inputs used (``const.lam_a`` is term (a)).
    """

    mu: np.ndarray
    log_std: np.ndarray
    u: np.ndarray
    actions: np.ndarray
    log_pi: np.ndarray
    q1: np.ndarray
    q2: np.ndarray
    qxi_mean: np.ndarray | None
    lam: np.ndarray
    mi: np.ndarray
    const: ActorConstants


@dataclass(frozen=True)
class StepRecord(Record):
    """Every intermediate of one VM3-AC step (:func:`compute_gradients`), in computation order.

    Attributes
    ----------
    actor : ActorRecord
        The actor pass (policy heads, a~, log pi, both critics at a~, q_xi, M^i).
    loss_actor : (N,)
        eq:loss_actor_va.
    v_hat : (N, B)
        The V target (eq:practical_value).
    v : (N, B)
        ``V^i(x_b)`` (I-SAC: ``V^i(o^i_b)``).
    loss_v : (N,)
    v_bar_next : (N, B)
        ``V_bar^i(x'_b)``.
    q_hat : (N, B)
        The critic target (eq:loss_critic2).
    q : (2, N, B)
        ``Q^{i,k}(x_b, a_b)`` at the buffer actions, ``q[k-1, i]``.
    loss_q : (2, N)
        eq:loss_critic1, ``loss_q[k-1, i]``.

    ``log_pi`` and ``mi`` (``(N, B)``) read the actor record.
    """

    actor: ActorRecord
    loss_actor: np.ndarray
    v_hat: np.ndarray
    v: np.ndarray
    loss_v: np.ndarray
    v_bar_next: np.ndarray
    q_hat: np.ndarray
    q: np.ndarray
    loss_q: np.ndarray

    @property
    def log_pi(self) -> np.ndarray:
        """``log pi^i`` of the fresh actions, ``(N, B)``."""
        return self.actor.log_pi

    @property
    def mi(self) -> np.ndarray:
        """``M^i``, ``(N, B)``."""
        return self.actor.mi


# ------------------------------------------------------------------ MADDPG
@dataclass(frozen=True)
class MADDPGRecord(Record):
    """Every intermediate of one MADDPG step (:func:`compute_gradients`), in computation order.

    Attributes
    ----------
    actions_next : (N, B, A)
        Target actions ``mu'^i(o'^i_b)``.
    q_next : (N, B)
        ``Q'^i(x'_b, mu'(o'_b))``.
    y : (N, B)
        The critic target.
    q : (N, B)
        ``Q^i(x_b, a_b)`` at the buffer actions.
    loss_q : (N,)
    pre, mu : (N, B, A)
        The policy's pre-tanh output and ``mu^i(o^i_b) = tanh(pre)``.
    q_actor : (N, B)
        ``Q^i`` at the actor's input (own action ``mu^i``, others from the buffer).
    loss_actor : (N,)
    """

    actions_next: np.ndarray
    q_next: np.ndarray
    y: np.ndarray
    q: np.ndarray
    loss_q: np.ndarray
    pre: np.ndarray
    mu: np.ndarray
    q_actor: np.ndarray
    loss_actor: np.ndarray


@dataclass(frozen=True)
class MADDPGActorRecord:
    """The actor pass of :func:`actor_loss`: ``pre, mu (N, B, A)`` and ``q (N, B)``."""

    pre: np.ndarray
    mu: np.ndarray
    q: np.ndarray


# ------------------------------------------------------------------- MAVEN
@dataclass(frozen=True)
class DiscRecord:
    """The discriminator pass: ``log_probs (B, K)`` = ``log q(. | x, a~)``, ``log_q (B,)`` at z."""

    log_probs: np.ndarray
    log_q: np.ndarray


@dataclass(frozen=True)
class MAVENActorRecord:
    """The actor pass of :func:`actor_loss`, in computation order (D-121, D-123).

    ``z (B, K)`` = onehot(z); ``mu, log_std, u, actions (N, B, A)`` (heads at
    ``[o, onehot(z)]``, ``u = m + exp(l) eps``, ``a~ = tanh(u)``); ``log_pi, q1,
    q2 (N, B)``; ``disc`` the :class:`DiscRecord`; ``loss_actor (N,)``;
    ``loss_mi`` the float ``L_MI``.  ``aux`` is the tuple
    ``(a, log_pi, q1, q2, log_q)`` :func:`critic_losses` takes.
    """

    z: np.ndarray
    mu: np.ndarray
    log_std: np.ndarray
    u: np.ndarray
    actions: np.ndarray
    log_pi: np.ndarray
    q1: np.ndarray
    q2: np.ndarray
    disc: DiscRecord
    loss_actor: np.ndarray
    loss_mi: float

    @property
    def aux(self) -> tuple:
        """``(a, log_pi, q1, q2, log_q)``."""
        return self.actions, self.log_pi, self.q1, self.q2, self.disc.log_q


@dataclass(frozen=True)
class MAVENRecord(Record):
    """Every intermediate of one MAVEN step (:func:`compute_gradients`), in computation order.

    ``actor`` the :class:`MAVENActorRecord`; ``loss_actor (N,)``; ``loss_mi ()``
    (a float64 array); ``v_hat, v, v_bar_next, q_hat (N, B)`` (``V(x, z)``,
    ``V_bar(x', z)``); ``loss_v (N,)``; ``q (2, N, B)`` both critics at the
    buffer actions; ``loss_q (2, N)``.  ``log_pi (N, B)`` and ``log_q (B,)``
    read the actor record.
    """

    actor: MAVENActorRecord
    loss_actor: np.ndarray
    loss_mi: np.ndarray
    v_hat: np.ndarray
    v: np.ndarray
    loss_v: np.ndarray
    v_bar_next: np.ndarray
    q_hat: np.ndarray
    q: np.ndarray
    loss_q: np.ndarray

    @property
    def log_pi(self) -> np.ndarray:
        """``log pi^i(a~^i | o^i, z)``, ``(N, B)``."""
        return self.actor.log_pi

    @property
    def log_q(self) -> np.ndarray:
        """``log q(z_b | x_b, a~_b)``, ``(B,)``."""
        return self.actor.disc.log_q


@dataclass(frozen=True)
class CriticRecord:
    """The critic pass of :func:`critic_pass`: ``v_hat, v, v_bar_next, q_hat (N, B)``,
    ``loss_v (N,)``, ``q (2, N, B)``, ``loss_q (2, N)``."""

    v_hat: np.ndarray
    v: np.ndarray
    loss_v: np.ndarray
    v_bar_next: np.ndarray
    q_hat: np.ndarray
    q: np.ndarray
    loss_q: np.ndarray
