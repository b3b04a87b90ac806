"""Multi-walker (Appendix D): the real ``multiwalker`` of ``pettingzoo[sisl]``, paper preset.

The walkers, the package, Box2D and the terrain are the package's own; this
module only builds it with the paper's settings and fixes how the episode end
is reported.  It is created with ``pettingzoo.make("parallel",
"sisl/multiwalker-v10", ...)`` (pettingzoo 1.28 has ``make``; version 1.28
ships ``multiwalker_v10``, the successor of the paper-era ``v9``); on a
pettingzoo without ``make`` the module's own ``parallel_env`` is used (D-53).

Paper settings (Appendix D) and how they map onto the package (D-53):

- T = 500: ``max_cycles``, enforced here (D-54).
- R1 = 10 d, d the package's forward distance: the package pays
  ``forward_reward * 130 / SCALE * d`` per step (``multiwalker_base``,
  SCALE = 30), so ``forward_reward = 10 * SCALE / 130 = 30 / 13``.
- R2 = -10 for a fall: ``fall_reward = -10``; R2 is local, so
  ``shared_reward = False`` (each walker keeps its own fall penalty; R1 is the
  same for every walker either way).
- The drop penalty is ambiguous (the paper: "R2 if the agent drops the package
  or falls"; the package's own default is -100): ``drop_reward``, default -10,
  is passed as the package's ``terminate_reward``.
- The episode ends when any walker falls (``terminate_on_fall = True``).
- The package's head-angle shaping ``-5 * change of |hull angle|`` is kept: it
  is part of the real environment though the paper does not mention it.

Time limit (D-54): the package is built with ``max_cycles = T + 1`` so its own
limit never fires, and this adapter reports step T as a truncation of every
walker (the learner bootstraps there); a fall or drop is a termination.  Older
multiwalker versions (v9) reported their limit as a termination; this way the
report is right with either version.
"""

from __future__ import annotations

import importlib
import warnings
from types import ModuleType
from typing import ClassVar

import numpy as np
import pettingzoo
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import aec_wrapper_fn

from vm3ac_ref.envs.physics import check_actions

#: The registry id of the installed package's multiwalker (pettingzoo 1.28).
MULTIWALKER_ID = "sisl/multiwalker-v10"
#: Literal gain of the package's forward shaping, ``forward_reward * 130 * x / SCALE``
#: (``pettingzoo/sisl/multiwalker/multiwalker_base.py``, ``scroll_subroutine``).
PACKAGE_SHAPING_GAIN = 130.0
#: R1 = 10 d (Appendix D): reward per unit of forward distance of the package.
PAPER_REWARD_PER_DISTANCE = 10.0


def _package_base() -> ModuleType:
    """Import ``multiwalker_base`` (and Box2D) with its import-time DeprecationWarnings ignored.

    Box2D's SWIG bindings warn while they load; turned into errors (``-W error``,
    ``warnings.simplefilter("error")``) those warnings crash the interpreter
    with a segmentation fault instead of raising.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        return importlib.import_module("pettingzoo.sisl.multiwalker.multiwalker_base")


def paper_forward_reward() -> float:
    """Appendix D (multi-walker): the ``forward_reward`` that makes R1 = 10 d exactly.

    The package pays ``forward_reward * 130 / SCALE`` per unit of package
    displacement d, so ``forward_reward = 10 * SCALE / 130`` (= 30/13 with the
    package's SCALE = 30, imported from the package).
    """
    return PAPER_REWARD_PER_DISTANCE * _package_base().SCALE / PACKAGE_SHAPING_GAIN


def make_package_env(**kwargs) -> ParallelEnv:
    """The package's multiwalker ParallelEnv: ``pettingzoo.make`` if available (D-53).

    Falls back to ``pettingzoo.sisl.multiwalker.multiwalker.parallel_env`` on a
    pettingzoo without ``make`` (before the registry API).
    """
    _package_base()
    make = getattr(pettingzoo, "make", None)
    if make is not None:
        return make("parallel", MULTIWALKER_ID, **kwargs)
    from pettingzoo.sisl.multiwalker.multiwalker import parallel_env as package_parallel_env

    return package_parallel_env(**kwargs)


class MultiwalkerEnv(ParallelEnv):
    """The package's multiwalker with the paper's preset and truncation at T (D-53, D-54).

    Parameters
    ----------
    n_walkers : int
        N (2, 3 or 4 in the paper).
    max_cycles : int
        T (500 in the paper); reaching it is a truncation.
    forward_reward : float or None
        The package's ``forward_reward``; None means :func:`paper_forward_reward` (R1 = 10 d).
    fall_reward : float
        R2 for a fallen walker (-10 in the paper).
    drop_reward : float
        The package's ``terminate_reward``, paid to every walker when the episode
        ends by a fall or a drop (ambiguous in the paper; -10, D-53).
    shared_reward : bool
        Average rewards over walkers (False: R2 stays local, D-53).
    terminate_on_fall : bool
        End the episode when any walker falls (True, Appendix D).
    remove_on_fall : bool
        The package's option; False keeps every walker's body so ``state()`` stays defined.
    position_noise, angle_noise : float
        The package's observation noise (its defaults, 1e-3).
    terrain_length : int
        The package's terrain length in steps (its default, 200).
    render_mode : None
    """

    metadata: ClassVar[dict] = {
        "name": "multiwalker_vm3ac",
        "render_modes": [],
        "is_parallelizable": True,
    }

    def __init__(
        self,
        n_walkers: int = 3,
        max_cycles: int = 500,
        forward_reward: float | None = None,
        fall_reward: float = -10.0,
        drop_reward: float = -10.0,
        shared_reward: bool = False,
        terminate_on_fall: bool = True,
        remove_on_fall: bool = False,
        position_noise: float = 1e-3,
        angle_noise: float = 1e-3,
        terrain_length: int = 200,
        render_mode: str | None = None,
    ) -> None:
        if not (isinstance(max_cycles, int | np.integer) and max_cycles >= 1):
            raise ValueError(f"max_cycles: expected an integer >= 1, got {max_cycles!r}")
        if render_mode is not None:
            raise ValueError(f"render_mode: expected None (no rendering), got {render_mode!r}")
        self.render_mode = None
        self.max_cycles = int(max_cycles)
        self.forward_reward = paper_forward_reward() if forward_reward is None else forward_reward
        self.package_env = make_package_env(
            n_walkers=n_walkers,
            max_cycles=self.max_cycles + 1,  # D-54: the package's own limit never fires
            forward_reward=self.forward_reward,
            fall_reward=fall_reward,
            terminate_reward=drop_reward,
            shared_reward=shared_reward,
            terminate_on_fall=terminate_on_fall,
            remove_on_fall=remove_on_fall,
            position_noise=position_noise,
            angle_noise=angle_noise,
            terrain_length=terrain_length,
        )
        self.possible_agents = list(self.package_env.possible_agents)
        self.agents: list[str] = []
        self.state_space = self.package_env.state_space
        self._t = 0

    def observation_space(self, agent: str) -> spaces.Box:
        """The package's Box(-inf, inf, (31,)) observation space."""
        return self.package_env.observation_space(agent)

    def action_space(self, agent: str) -> spaces.Box:
        """The package's Box(-1, 1, (4,)) torque space."""
        return self.package_env.action_space(agent)

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        """Reset the package; a seed reseeds it, None continues its generator (D-59)."""
        obs, infos = self.package_env.reset(seed=seed, options=options)
        self._t = 0
        self.agents = self.possible_agents[:]
        return obs, infos

    def step(self, actions: dict[str, np.ndarray]) -> tuple[dict, dict, dict, dict, dict]:
        """One joint step; step T is a truncation, a fall or drop a termination (D-54).

        Actions are checked (finite, shape (4,)) and clipped to [-1, 1] (D-41).
        """
        if not self.agents:
            raise RuntimeError(f"{self}: step() after the episode ended; call reset() first")
        u = check_actions(actions, self.agents, 4)  # (N, 4), clipped  D-41
        dtype = self.action_space(self.agents[0]).dtype
        obs, rewards, terms, _, infos = self.package_env.step(
            dict(zip(self.agents, u.astype(dtype), strict=True))
        )
        self._t += 1
        at_limit = self._t >= self.max_cycles
        live = self.agents
        terminations = {a: bool(terms.get(a, False)) for a in live}
        truncations = {a: at_limit and not terminations[a] for a in live}  # D-54
        self.agents = [a for a in live if not (terminations[a] or truncations[a])]
        rewards = {a: float(rewards[a]) for a in live}
        return obs, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """The package's global state (walker observations and package pose)."""
        return self.package_env.state()

    def close(self) -> None:
        """Close the package environment."""
        self.package_env.close()


def parallel_env(**kwargs) -> MultiwalkerEnv:
    """The multiwalker ParallelEnv; keyword arguments as in :class:`MultiwalkerEnv`."""
    return MultiwalkerEnv(**kwargs)


#: The AEC form (``pettingzoo.utils.parallel_to_aec``), used by pettingzoo's max_cycles_test.
env = aec_wrapper_fn(parallel_env)
