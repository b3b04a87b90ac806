"""Coordination games with optima in closed form: the mechanism of the paper, decidable.

Three PettingZoo ParallelEnv games (issue 22), every one a repeated matrix-free game
on one state: N agents, actions ``Box(-1, 1, (A,), float32)``, a shared reward that
depends only on the joint action of the step, and the observation
``[1, t / T]`` (``Box(0, 1, (2,), float32)``: a constant and the step fraction, so a
multi-step game tells its steps apart).  Registry names (``vm3ac_ref.envs.registry``):

======================  ===========================================  =====  ====  ====
name                    game                                         N      A     T
======================  ===========================================  =====  ====  ====
coordination-n2, -n3    :class:`CoordinationEnv` (sides)             2, 3   1     1
coordination-n2-t10,    the same, repeated T = 10 steps              2, 3   1     10
coordination-n3-t10
overgen-n2, overgen-n3  :class:`OvergenEnv` (relative                2, 3   1     1
                        overgeneralization)
meeting-n2              :class:`MeetingEnv` (two goals)              2      2     1
======================  ===========================================  =====  ====  ====

Episode end (D-265): with T = 1 the game is one-shot, and its step ends the episode
by *termination* (a real end: ``ArrayEnv`` reports ``terminated``, the buffer stores
1.0 and the critic target is the reward, no bootstrap); with T > 1 the episode ends
by *truncation* at T (a time limit, bootstrapped like the paper's environments, D-52).

Each game declares, in :meth:`coordination_spec`, a
:class:`~vm3ac_ref.coordination.CoordinationSpec`: its named optima as joint actions
``(K, N, A)`` (the best first), the per-step reward at each in closed form, a
tolerance per optimum (sup norm over agents and action dimensions; D-266) and the
per-agent discretisation for mutual information (nearest symbol; D-267).
:func:`vm3ac_ref.envs.registry.coordination_spec` returns it from a name or a built
environment.  The per-step reward is a pure function of the joint actions
(:func:`coordination_payoff`, :func:`overgen_payoff`, :func:`meeting_payoff`), and a
return is the sum over steps of the mean reward over agents (D-92), here T times the
shared per-step reward at a constant joint action.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import aec_wrapper_fn
from scipy.special import log_expit, ndtr

from vm3ac_ref.coordination import CoordinationSpec
from vm3ac_ref.envs.physics import check_actions

# --------------------------------------------------------------- the constants (D-268..D-270)
#: k, the sharpness of the coordination game's sides: sigma(k a) >= 0.9933 for a >= 0.5.
SHARPNESS = 10.0
#: Tolerance of the coordination game's optima: every action within 0.5 of +1 (resp. -1).
COORDINATION_TOLERANCE = 0.5
#: Relative overgeneralization: (height h, centre c, width s) of the narrow (better) bump,
#: then of the wide (mediocre) one; each bump sits on the diagonal a = c (1, ..., 1).
NARROW = (1.0, 0.5, 0.15)
WIDE = (0.5, -0.5, 0.5)
#: The meeting game's two goals (rows, A = 2) and the width w of the reward around them.
GOALS = ((0.5, 0.0), (-0.5, 0.0))
MEETING_WIDTH = 0.25
#: Tolerance of the meeting game's optima: every coordinate within 0.1 of the goal's.
MEETING_TOLERANCE = 0.1
#: Length of every observation: a constant 1 and the step fraction t / T.
OBS_DIM = 2


# ------------------------------------------------------------------------------ payoffs
def coordination_payoff(actions: np.ndarray, sharpness: float = SHARPNESS) -> np.ndarray:
    """Coordination payoff, the smooth counterpart of derivations 3.7: ``(M, N, 1) -> (M,)``.

    ``r(a) = prod_i sigma(k a_i) + prod_i sigma(-k a_i)``, k = ``sharpness``: about 1
    when every action falls on the same side of 0, about 0 when they split; computed
    as ``exp(sum_i log sigma(+-k a_i))`` (stable at any k).
    """
    u = sharpness * actions[..., 0]  # (M, N)
    return np.exp(log_expit(u).sum(axis=1)) + np.exp(log_expit(-u).sum(axis=1))  # (M,)


def overgen_payoff(
    actions: np.ndarray, heights: np.ndarray, centres: np.ndarray, widths: np.ndarray
) -> np.ndarray:
    """Relative-overgeneralization payoff: ``(M, N, 1) -> (M,)``; bumps b of ``(B,)`` arrays.

    ``r(a) = max_b h_b exp(-|a - c_b 1|^2 / (2 s_b^2))``: the larger of Gaussian bumps
    of height h_b, centre c_b (1, ..., 1) and width s_b over the joint action a (N,).
    """
    d2 = np.square(actions[:, None, :, 0] - centres[None, :, None]).sum(axis=2)  # (M, B)
    return (heights * np.exp(-d2 / (2.0 * np.square(widths)))).max(axis=1)  # (M,)


def meeting_payoff(actions: np.ndarray, goals: np.ndarray, width: float) -> np.ndarray:
    """Meeting payoff: ``(M, N, A), goals (G, A) -> (M,)``.

    ``r(a) = max_g exp(-sum_i |a_i - q_g|^2 / (2 w^2))``: 1 when every agent is on
    the same goal q_g, falling with the summed squared distance to the nearest
    common goal (about e^-8 when two agents sit on the two goals, w = 0.25).
    """
    d2 = np.square(actions[:, None] - goals[None, :, None, :]).sum(axis=(2, 3))  # (M, G)
    return np.exp(-d2.min(axis=1) / (2.0 * width**2))  # (M,)


# ------------------------------------------------------------- the environments
class RepeatedGameEnv(ParallelEnv, ABC):
    """A shared-reward game on one state, played T times; the observation is ``[1, t / T]``.

    Parameters
    ----------
    n_agents : int
        N >= 2.
    act_dim : int
        A, the length of every agent's action.
    max_cycles : int
        T >= 1, steps per episode: T = 1 ends by termination, T > 1 by truncation (D-265).
    render_mode : None
        Rendering is not implemented.
    """

    metadata: ClassVar[dict] = {
        "name": "coordination_v0",
        "render_modes": [],
        "is_parallelizable": True,
    }
    game = ""

    def __init__(self, n_agents: int, act_dim: int, max_cycles: int, render_mode=None) -> None:
        for name, value, low in (("n_agents", n_agents, 2), ("max_cycles", max_cycles, 1)):
            if not (isinstance(value, int | np.integer) and value >= low):
                raise ValueError(f"{name}: expected an integer >= {low}, got {value!r}")
        if render_mode is not None:
            raise ValueError(f"render_mode: expected None (no rendering), got {render_mode!r}")
        self.render_mode = None
        self.n_agents, self.act_dim, self.max_cycles = int(n_agents), int(act_dim), int(max_cycles)
        self.possible_agents = [f"agent_{i}" for i in range(self.n_agents)]
        self.agents: list[str] = []
        self._obs_spaces = {
            a: spaces.Box(0.0, 1.0, (OBS_DIM,), np.float32) for a in self.possible_agents
        }
        self._act_spaces = {
            a: spaces.Box(-1.0, 1.0, (self.act_dim,), np.float32) for a in self.possible_agents
        }
        self._t = 0

    @abstractmethod
    def payoff(self, actions: np.ndarray) -> np.ndarray:
        """The per-step shared reward of joint actions: ``(M, N, A) -> (M,)``."""

    @abstractmethod
    def coordination_spec(self) -> CoordinationSpec:
        """The game's optima, tolerances and discretisation."""

    def observation_space(self, agent: str) -> spaces.Box:
        """``Box(0, 1, (2,), float32)``: ``[1, t / T]``, the same object on every call."""
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        """``Box(-1, 1, (A,), float32)``, the same object on every call."""
        return self._act_spaces[agent]

    def _observations(self, agents: list[str]) -> dict[str, np.ndarray]:
        obs = np.array([1.0, self._t / self.max_cycles], dtype=np.float32)  # (2,)
        return {a: obs.copy() for a in agents}

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        """Start an episode at t = 0 (the games are deterministic: ``seed`` changes nothing)."""
        self._t = 0
        self.agents = self.possible_agents[:]
        return self._observations(self.agents), {a: {} for a in self.agents}

    def step(self, actions: dict[str, np.ndarray]) -> tuple[dict, dict, dict, dict, dict]:
        """Pay every live agent the shared reward of the joint action; the five dictionaries.

        Raises
        ------
        RuntimeError
            When called after the episode ended, before ``reset``.
        ValueError
            On a missing agent, a wrong shape or a NaN/inf action (clipped to [-1, 1]).
        """
        agents = self.agents
        if not agents:
            raise RuntimeError(f"{self}: step() after the episode ended; call reset() first")
        joint = check_actions(actions, agents, self.act_dim)  # (N, A), clipped
        reward = float(self.payoff(joint[None])[0])
        self._t += 1
        end = self._t >= self.max_cycles
        terminated, truncated = end and self.max_cycles == 1, end and self.max_cycles > 1  # D-265
        obs = self._observations(agents)
        if end:
            self.agents = []
        return (
            obs,
            dict.fromkeys(agents, reward),
            dict.fromkeys(agents, terminated),
            dict.fromkeys(agents, truncated),
            {a: {} for a in agents},
        )

    def _spec(self, optima, names, tolerance, symbols, symbol_names) -> CoordinationSpec:
        optima = np.array(optima, dtype=np.float64)  # (K, N, A)
        return CoordinationSpec(
            game=self.game,
            n_agents=self.n_agents,
            act_dim=self.act_dim,
            horizon=self.max_cycles,
            optima=optima,
            optimum_names=tuple(names),
            optimum_rewards=self.payoff(optima),
            tolerance=tolerance,
            symbols=symbols,
            symbol_names=tuple(symbol_names),
            payoff=self.payoff,
        )

    def __str__(self) -> str:
        return f"{type(self).__name__}(N={self.n_agents}, A={self.act_dim}, T={self.max_cycles})"


class CoordinationEnv(RepeatedGameEnv):
    """Pick a side together: the continuous counterpart of the game of derivations 3.7.

    N agents, one-dimensional actions a_i in [-1, 1], the shared reward
    ``r(a) = prod_i sigma(k a_i) + prod_i sigma(-k a_i)`` (:func:`coordination_payoff`,
    k = ``sharpness`` = 10, D-268): about 1 when every action falls on the same side
    of 0, about 0 when they split, smooth so that gradients exist.

    Closed forms (``tests/test_envs_coordination.py``):

    - r is affine in each sigma(k a_i) with the others fixed, so its maximum over the
      cube is at a vertex, and over vertices at "all +1" and "all -1": two equally good
      coordinated optima, ``r* = sigma(k)^N + sigma(-k)^N`` (0.99991 at N = 2, k = 10).
    - r(0) = 2^(1-N); uniformly random actions (independent, symmetric) also earn
      E r = 2 (1/2)^N = 2^(1-N), and so does each agent picking +1 or -1 on its own
      with probability 1/2 (since sigma(k) + sigma(-k) = 1): 1/2 at N = 2, 1/4 at N = 3,
      the tabular game's value of uniform or independent-latent play.
    - Split sides (agent 0 at +1, the others at -1): ``sigma(k) sigma(-k)^(N-1) +
      sigma(-k) sigma(k)^(N-1)``, about 4.5e-5 at N = 2.

    Tolerance: a joint action is at an optimum when every action is within 0.5 of
    its +1 (or -1), where r >= sigma(5)^N (0.987 at N = 2, 0.980 at N = 3; D-266).
    Discretisation for MI: the nearer of +1 and -1, i.e. the side (0 counts as +).

    Tabular prediction (derivations 3.7; one state, reward 1 iff all agree, |Z| = 2):
    VM3 theory (marginal entropy, shared latent) coordinates at every beta (reward 1,
    I(a^1; a^2) = log 2, and 1/2^(N-1) under independent per-agent latents); MA-SAC
    coordinates only for beta < 1/2 (N = 2: 0.912 at beta = 0.3, uniform play 0.5 from
    beta = 0.6); dim(z) = 0 is MA-SAC at beta / N (0.912 at 0.6, 0.5 at 1.2); the
    practical convention (conditional entropy, stop-gradient) keeps a softened
    coordination at beta = 0.3 (0.995, MI 0.66) and plays uniformly from beta = 0.6.
    N = 3, beta = 0.3 / 0.6 / 1.2 / 2.5: MA-SAC 0.867 / 0.25 / 0.25 / 0.25, dim(z) = 0
    1.000 / 0.979 / 0.629 / 0.25, theory 1 at every beta, practical 0.999 / 0.25 ....
    The continuous game tests the same mechanism with a differential entropy: a
    unimodal policy cannot spread over both sides while coordinated; a shared latent can.

    With ``max_cycles`` T > 1 the game is repeated T times (the observation carries
    t / T; truncation at T, D-265), so critics, bootstrapped targets and the target
    networks are exercised; every return above is multiplied by T.
    """

    game = "coordination"

    def __init__(
        self,
        n_agents: int = 2,
        max_cycles: int = 1,
        sharpness: float = SHARPNESS,
        render_mode=None,
    ) -> None:
        super().__init__(n_agents, 1, max_cycles, render_mode)
        if not (isinstance(sharpness, int | float) and 0 < sharpness < np.inf):
            raise ValueError(f"sharpness: expected a finite number > 0, got {sharpness!r}")
        self.sharpness = float(sharpness)

    def payoff(self, actions: np.ndarray) -> np.ndarray:
        """:func:`coordination_payoff` at this game's sharpness: ``(M, N, 1) -> (M,)``."""
        return coordination_payoff(actions, self.sharpness)

    def coordination_spec(self) -> CoordinationSpec:
        """Optima "all+1" and "all-1" (equal rewards), tolerance 0.5, symbols +1 / -1."""
        n = self.n_agents
        optima = [np.ones((n, 1)), -np.ones((n, 1))]  # (K=2, N, 1)
        tol = np.full(2, COORDINATION_TOLERANCE)  # D-266
        return self._spec(optima, ("all+1", "all-1"), tol, [[1.0], [-1.0]], ("+", "-"))


class OvergenEnv(RepeatedGameEnv):
    """Relative overgeneralization: a wide mediocre basin against a narrow better one.

    N agents, one-dimensional actions, the shared reward (:func:`overgen_payoff`)
    ``r(a) = max(h_n exp(-|a - c_n 1|^2 / (2 s_n^2)), h_w exp(-|a - c_w 1|^2 / (2 s_w^2)))``
    with the narrow bump (h_n, c_n, s_n) = (1, 0.5, 0.15) and the wide bump
    (h_w, c_w, s_w) = (0.5, -0.5, 0.5) (D-269).

    Closed forms:

    - The optimum is the narrow bump's centre, ``a = 0.5 (1, ..., 1)``, reward h_n = 1
      (the maximum: each bump is at most its height, h_n > h_w); the wide basin's
      centre ``a = -0.5 (1, ..., 1)`` is a strict local maximum with reward h_w = 0.5
      (there the narrow bump is below e^-22, so the wide one is the larger nearby).
    - A learner that averages its reward over partners exploring uniformly on
      [-1, 1] sees ``R(a_i) = E_{a_-i} r(a_i, a_-i)``, bounded by the bumps averaged
      one at a time, ``max(W(a_i), V(a_i)) <= R(a_i) <= W(a_i) + V(a_i)``, where
      ``W(a_i) = h_w g_w(a_i) m_w^(N-1)``, ``V(a_i) = h_n g_n(a_i) m_n^(N-1)``,
      ``g_b(x) = exp(-(x - c_b)^2 / (2 s_b^2))`` and
      ``m_b = (1/2) int_-1^1 g_b = s_b sqrt(pi / 2) (Phi((1 - c_b) / s_b) - Phi((-1 - c_b) / s_b))``
      (:func:`overgen_partner_mean`).  At the presets, ``W(c_w) = h_w m_w^(N-1)``
      exceeds ``max_x (W(x) + V(x))`` over the narrow side x > 0 (N = 2: 0.263 against
      0.225; N = 3: 0.139 against 0.084), so the averaging learner prefers the wide
      basin; its preferred action is c_w = -0.5 to within 1e-9 (the narrow bump and
      its slope are below e^-22 there).  The trap is moderate at N = 2 (R(c_w) / R(c_n)
      = 0.263 / 0.218 = 1.21) and strong at N = 3 (0.139 / 0.054 = 2.6).
      ``tests/test_envs_coordination.py`` checks R by numerical integration (scipy)
      on a grid of a_i.

    Tolerance: at optimum b when every action is within s_b / 2 of c_b (0.075 at the
    narrow one, 0.25 at the wide one; D-266); inside the narrow box the reward is at
    least h_n exp(-N / 8) > h_w, i.e. better than the wide optimum.
    Discretisation for MI: the nearer of the two centres (the side of 0).

    What it tests: whether the variants escape the averaging trap (MADDPG and SAC
    critics average over the partners' exploration; a shared latent, or an MI term,
    can make the exploration joint).  No tabular prediction exists.
    """

    game = "overgen"

    def __init__(
        self,
        n_agents: int = 2,
        max_cycles: int = 1,
        narrow: tuple = NARROW,
        wide: tuple = WIDE,
        render_mode=None,
    ) -> None:
        super().__init__(n_agents, 1, max_cycles, render_mode)
        try:
            bumps = np.array([narrow, wide], dtype=np.float64)  # (2, 3): height, centre, width
        except (TypeError, ValueError):
            bumps = None
        if bumps is None or bumps.shape != (2, 3) or not np.all(np.isfinite(bumps)):
            raise ValueError(
                f"narrow, wide: expected (height, centre, width) each, got {narrow}, {wide}"
            )
        self.heights, self.centres, self.widths = bumps.T.copy()  # (2,) each, narrow first
        self._check_bumps()

    def _check_bumps(self) -> None:
        """ValueError unless the narrow bump is the better optimum, the wide a local one."""
        (h_n, h_w), (c_n, c_w), (s_n, s_w) = self.heights, self.centres, self.widths
        if not (0 < h_w < h_n and s_n > 0 and s_w > 0 and abs(c_n) < 1 and abs(c_w) < 1):
            raise ValueError(
                "narrow, wide: expected 0 < wide height < narrow height, widths > 0 and "
                f"centres in (-1, 1), got heights {self.heights}, centres {self.centres}, "
                f"widths {self.widths}"
            )
        narrow_at_wide = h_n * np.exp(-self.n_agents * (c_n - c_w) ** 2 / (2 * s_n**2))
        if not narrow_at_wide < h_w:
            raise ValueError("narrow, wide: the narrow bump covers the wide one's centre")

    def payoff(self, actions: np.ndarray) -> np.ndarray:
        """:func:`overgen_payoff` at this game's bumps: ``(M, N, 1) -> (M,)``."""
        return overgen_payoff(actions, self.heights, self.centres, self.widths)

    def averaged_bounds(self, a_i: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(W(a_i), V(a_i))``, each bump averaged over uniform partners: ``(P,) -> (P,), (P,)``.

        The averaging learner's reward R satisfies ``max(W, V) <= R <= W + V``.
        """
        if not (isinstance(a_i, np.ndarray) and a_i.ndim == 1):
            raise ValueError(f"a_i: expected a 1-D array of actions (P,), got {a_i!r}")
        m = overgen_partner_mean(self.centres, self.widths)  # (2,)
        g = np.exp(-np.square(a_i[:, None] - self.centres) / (2 * self.widths**2))  # (P, 2)
        bumps = self.heights * g * m ** (self.n_agents - 1)  # (P, 2): narrow V, wide W
        return bumps[:, 1], bumps[:, 0]

    def coordination_spec(self) -> CoordinationSpec:
        """Optima "narrow" (the better) and "wide", tolerance s_b / 2, symbols the centres."""
        n = self.n_agents
        optima = self.centres[:, None, None] * np.ones((2, n, 1))  # (K=2, N, 1)
        names = ("narrow", "wide")
        return self._spec(optima, names, self.widths / 2, self.centres[:, None], names)  # D-266


def overgen_partner_mean(centres: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """``m_b = (1/2) int_-1^1 exp(-(x - c_b)^2 / (2 s_b^2)) dx``: ``(B,), (B,) -> (B,)``.

    The mean of a bump's one-agent factor under a partner uniform on [-1, 1]:
    ``s_b sqrt(pi / 2) (Phi((1 - c_b) / s_b) - Phi((-1 - c_b) / s_b))``.
    """
    upper, lower = ndtr((1.0 - centres) / widths), ndtr((-1.0 - centres) / widths)
    return widths * np.sqrt(np.pi / 2.0) * (upper - lower)  # (B,)


class MeetingEnv(RepeatedGameEnv):
    """Meet at one of two goals: correlated choice needs a shared latent, or luck.

    N agents (2 by default), two-dimensional actions a_i in [-1, 1]^2 (a position),
    two goals q_0 = (0.5, 0), q_1 = (-0.5, 0), and the shared reward
    (:func:`meeting_payoff`) ``r(a) = max_g exp(-sum_i |a_i - q_g|^2 / (2 w^2))``,
    w = 0.25 (D-270).

    Closed forms:

    - Optima: every agent on q_0, or every agent on q_1, reward exactly 1 (the only
      joint actions with r = 1).
    - Two agents on different goals: ``exp(-|q_0 - q_1|^2 / (2 w^2)) = e^-8`` (N = 2).
    - Each agent picking a goal on its own with probability 1/2 (independent sampling,
      or independent per-agent latents): ``(1 + e^-8) / 2`` at N = 2, against 1 for a
      choice correlated by a shared latent (``exec_z=shared_seed``).
    - Zero action (both at the midpoint): ``exp(-N |q_0|^2 / (2 w^2)) = e^-4`` (N = 2).

    Tolerance: every coordinate within 0.1 of the goal's (r >= exp(-0.32) = 0.73 at
    N = 2; D-266).  Discretisation for MI: the nearer goal.

    What it tests: unlike :class:`CoordinationEnv`, whose reward is a half-space, the
    goals are small targets in a plane, so a policy that spreads its mass between them
    loses reward unless the spread is joint; the second action coordinate must be held
    at 0.  A deterministic choice of one goal by every agent is also optimal, so the
    latent matters where the learner keeps its policies stochastic (the entropy term).
    """

    game = "meeting"

    def __init__(
        self,
        n_agents: int = 2,
        max_cycles: int = 1,
        width: float = MEETING_WIDTH,
        render_mode=None,
    ) -> None:
        super().__init__(n_agents, len(GOALS[0]), max_cycles, render_mode)
        if not (isinstance(width, int | float) and 0 < width < np.inf):
            raise ValueError(f"width: expected a finite number > 0, got {width!r}")
        self.width = float(width)
        self.goals = np.array(GOALS, dtype=np.float64)  # (G=2, A=2)

    def payoff(self, actions: np.ndarray) -> np.ndarray:
        """:func:`meeting_payoff` at this game's goals and width: ``(M, N, 2) -> (M,)``."""
        return meeting_payoff(actions, self.goals, self.width)

    def coordination_spec(self) -> CoordinationSpec:
        """Optima: everyone at goal 0, everyone at goal 1; tolerance 0.1; symbols the goals."""
        optima = np.broadcast_to(self.goals[:, None, :], (2, self.n_agents, 2))  # (K, N, A)
        tol = np.full(2, MEETING_TOLERANCE)  # D-266
        return self._spec(optima, ("goal0", "goal1"), tol, self.goals, ("goal0", "goal1"))


#: game name -> its environment class.
GAMES: dict[str, type[RepeatedGameEnv]] = {
    "coordination": CoordinationEnv,
    "overgen": OvergenEnv,
    "meeting": MeetingEnv,
}


def parallel_env(game: str = "coordination", **kwargs) -> RepeatedGameEnv:
    """The game ``game`` of :data:`GAMES`; keyword arguments as in its class."""
    if game not in GAMES:
        raise ValueError(f"game: expected one of {sorted(GAMES)}, got {game!r}")
    return GAMES[game](**kwargs)


#: The AEC form (``pettingzoo.utils.parallel_to_aec``), used by pettingzoo's max_cycles_test.
env = aec_wrapper_fn(parallel_env)
