"""ArrayEnv: any PettingZoo ParallelEnv with homogeneous Box spaces, as arrays.

The learner sees N agents in a fixed order (``possible_agents``) and works on
arrays with agents as the first axis:

- ``reset(seed) -> (obs (N, O), x (X,))``
- ``step(actions (N, A)) -> StepResult``

Contract (docs/decisions.md, docs/engineering.md):

- Actions are in the policy's range [-1, 1]; entries outside are clipped to
  it, then mapped affinely onto each agent's Box, ``(high + low) / 2 + a (high - low) / 2``,
  and cast to the Box's dtype (D-56).  NaN/inf or a wrong shape raise ValueError.
- x, the centralized input, is the environment's global ``state()`` when it
  provides one (``centralized="state"``), else the observations concatenated in
  agent order (``"obs"``); ``"auto"`` takes the state when there is a Box
  ``state_space`` (D-57).
- Episode end (D-55): the episode ends for every agent as soon as any agent
  terminates or truncates.  ``terminated`` = some agent terminated (a real end,
  no bootstrap); ``truncated`` = some agent truncated and none terminated (a
  time limit, bootstrap).  Never both.  Stepping after the end raises.
- All floats handed to the learner are float64 (observations, x, rewards).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from vm3ac_ref._checks import check_float_array, check_shape

CENTRALIZED_MODES = ("auto", "state", "obs")
#: The policy's action bounds as 0-d arrays (NumPy converts a Python float anew on every call).
_MINUS_ONE, _ONE = np.array(-1.0), np.array(1.0)


def _all_finite(x: np.ndarray) -> bool:
    """True when every entry of ``x`` is finite.

    A NaN or an inf makes the sum non-finite, so one reduction screens the array;
    only a non-finite sum (possibly an overflow of finite entries) is examined entrywise.
    """
    return math.isfinite(np.add.reduce(x, axis=None)) or bool(np.isfinite(x).all())


@dataclass(frozen=True)
class StepResult:
    """One joint step of an :class:`ArrayEnv`.

    Attributes
    ----------
    obs : ndarray, shape (N, O), float64
    x : ndarray, shape (X,), float64
        Centralized input after the step (D-57).
    rewards : ndarray, shape (N,), float64
        Per-agent rewards; shared rewards are broadcast.
    terminated : bool
        A real end of the episode: the learner does not bootstrap (D-55).
    truncated : bool
        A time limit: the learner bootstraps; never True together with ``terminated``.
    info : dict
        ``"agent_infos"`` (the environment's per-agent infos), ``"terminations"``,
        ``"truncations"`` (its per-agent flags) and ``"t"`` (steps taken this episode).
    """

    obs: np.ndarray
    x: np.ndarray
    rewards: np.ndarray
    terminated: bool
    truncated: bool
    info: dict = field(default_factory=dict)


def _homogeneous_box(env: ParallelEnv, kind: str) -> list[spaces.Box]:
    """Every agent's ``kind`` ("observation" or "action") space: 1-D Boxes of one shape."""
    agents = list(env.possible_agents)
    found = [getattr(env, f"{kind}_space")(a) for a in agents]
    for agent, space in zip(agents, found, strict=True):
        if not isinstance(space, spaces.Box) or len(space.shape) != 1:
            raise ValueError(
                f"{env}: agent {agent!r} has {kind} space {space}; ArrayEnv expects a 1-D "
                "gymnasium Box for every agent (e.g. continuous_actions=True for mpe2)"
            )
    shapes = {a: s.shape for a, s in zip(agents, found, strict=True)}
    if len(set(shapes.values())) != 1:
        raise ValueError(
            f"{env}: agents have different {kind} spaces {shapes}; ArrayEnv needs homogeneous "
            "agents (heterogeneous agents are not supported, see design.md)"
        )
    return found


def _action_bounds(env: ParallelEnv, boxes: list[spaces.Box]) -> tuple[np.ndarray, np.ndarray]:
    """Stacked finite action bounds ``low, high``, shape (N, A) each."""
    low = np.stack([b.low.astype(np.float64) for b in boxes])  # (N, A)
    high = np.stack([b.high.astype(np.float64) for b in boxes])  # (N, A)
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        raise ValueError(f"{env}: action Box bounds must be finite to rescale [-1, 1] onto them")
    return low, high


def _has_state(env: ParallelEnv) -> bool:
    return isinstance(getattr(env, "state_space", None), spaces.Box)


class ArrayEnv:
    """A PettingZoo ParallelEnv seen as arrays over a fixed agent order.

    Parameters
    ----------
    env : pettingzoo.ParallelEnv
        Every agent must have a 1-D Box observation space of one shape and a 1-D
        Box action space of one shape with finite bounds.
    centralized : {"auto", "state", "obs"}
        Source of the centralized input x (D-57).

    Attributes
    ----------
    agents : list of str
        The agent order of every array's first axis (``env.possible_agents``).
    n_agents, obs_dim, act_dim, x_dim : int
        N, O, A, X.
    max_steps : int or None
        The environment's ``max_cycles`` (the paper's T) when it has one.
    """

    def __init__(self, env: ParallelEnv, centralized: str = "auto") -> None:
        if centralized not in CENTRALIZED_MODES:
            raise ValueError(
                f"centralized: expected one of {CENTRALIZED_MODES}, got {centralized!r}"
            )
        if centralized == "state" and not _has_state(env):
            raise ValueError(f"centralized='state': {env} has no Box state_space")
        self.env = env
        self.agents = list(env.possible_agents)
        self._agent_set = set(self.agents)
        self.n_agents = len(self.agents)
        self.obs_dim = _homogeneous_box(env, "observation")[0].shape[0]
        act_boxes = _homogeneous_box(env, "action")
        self.act_dim = act_boxes[0].shape[0]
        low, high = _action_bounds(env, act_boxes)  # (N, A) each
        self._low, self._high = low, high
        self._center, self._half = (high + low) / 2, (high - low) / 2  # (N, A) each  D-56
        self._unit_boxes = bool(np.all(low == -1.0) and np.all(high == 1.0))
        self._act_dtypes = [b.dtype for b in act_boxes]
        self._act_shape = (self.n_agents, self.act_dim)
        self.use_state = centralized == "state" or (centralized == "auto" and _has_state(env))
        obs_x = self.n_agents * self.obs_dim
        self.x_dim = int(np.prod(env.state_space.shape)) if self.use_state else obs_x
        cycles = getattr(env, "max_cycles", None)
        self.max_steps = int(cycles) if isinstance(cycles, int | np.integer) else None
        self._done = True
        self._t = 0

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Start an episode: ``(obs (N, O), x (X,))``, float64; deterministic given the seed."""
        obs_dict, _ = self.env.reset(seed=seed)
        obs = self._stack_obs(obs_dict)  # (N, O)
        self._done = False
        self._t = 0
        return obs, self._centralized(obs)

    def step(self, actions: np.ndarray) -> StepResult:
        """Apply ``actions (N, A)`` in [-1, 1] (clipped, rescaled to each Box, D-56).

        Raises
        ------
        ValueError
            Wrong shape or dtype, NaN or inf in ``actions``.
        RuntimeError
            Called after the episode ended, before ``reset``.
        """
        if self._done:
            raise RuntimeError(
                "ArrayEnv.step: the episode has ended (or never began); call reset()"
            )
        self._check_actions(actions)
        scaled = self._rescale(actions)  # (N, A)
        act = dict(zip(self.agents, self._cast(scaled), strict=True))
        obs_dict, rew_dict, terms, truncs, infos = self.env.step(act)
        obs = self._stack_obs(obs_dict)  # (N, O)
        rewards = np.array([rew_dict[a] for a in self.agents], dtype=np.float64)  # (N,)
        terminated = any(map(terms.get, self.agents))  # D-55; a missing agent counts as False
        truncated = not terminated and any(map(truncs.get, self.agents))
        self._done = terminated or truncated
        self._t += 1
        info = {"agent_infos": infos, "terminations": terms, "truncations": truncs, "t": self._t}
        return StepResult(obs, self._centralized(obs), rewards, terminated, truncated, info)

    def close(self) -> None:
        """Close the wrapped environment."""
        self.env.close()

    def _check_actions(self, actions: np.ndarray) -> None:
        """ValueError unless ``actions`` is a finite float ndarray of shape (N, A)."""
        ok = isinstance(actions, np.ndarray) and actions.dtype.kind == "f"
        if not (ok and actions.shape == self._act_shape and _all_finite(actions)):
            check_float_array(actions, "actions", ndim=2)  # raises with the reason
            check_shape(actions, "actions", self._act_shape, "NA")

    def _rescale(self, actions: np.ndarray) -> np.ndarray:
        """Clip to [-1, 1], then map affinely onto [low, high] per agent (D-56). (N, A).

        On Box(-1, 1) spaces the map is the identity and is skipped; elsewhere the
        final clip only removes a rounding excess of ``center + a * half`` over the bounds.
        """
        a = actions.astype(np.float64)  # (N, A), a copy
        np.maximum(a, _MINUS_ONE, out=a)
        np.minimum(a, _ONE, out=a)
        if self._unit_boxes:
            return a
        return np.minimum(np.maximum(self._center + a * self._half, self._low), self._high)

    def _cast(self, scaled: np.ndarray) -> list[np.ndarray]:
        """Rows of ``scaled`` (N, A) in each agent's action dtype."""
        if len(set(self._act_dtypes)) == 1:
            return list(scaled.astype(self._act_dtypes[0], copy=False))  # N rows of (A,)
        return [row.astype(dtype) for row, dtype in zip(scaled, self._act_dtypes, strict=True)]

    def _stack_obs(self, obs_dict: dict) -> np.ndarray:
        if not obs_dict.keys() >= self._agent_set:
            missing = [a for a in self.agents if a not in obs_dict]
            raise ValueError(f"{self.env}: no observation for agents {missing}")
        obs = np.array([obs_dict[a] for a in self.agents], dtype=np.float64)  # (N, O)
        if obs.shape != (self.n_agents, self.obs_dim) or not _all_finite(obs):
            check_shape(obs, "observations", (self.n_agents, self.obs_dim), "NO")
            check_float_array(obs, f"{self.env} observations")
        return obs

    def _centralized(self, obs: np.ndarray) -> np.ndarray:
        if not self.use_state:
            return obs.reshape(-1)  # (N * O,)  D-57
        x = np.asarray(self.env.state(), dtype=np.float64).reshape(-1)  # (X,)
        if not _all_finite(x):
            check_float_array(x, f"{self.env} state")
        return x
