"""The paper's environments (Appendix D) and an adapter for any PettingZoo ParallelEnv.

- :mod:`.physics`: MPE particle physics, vectorized over entities.
- :mod:`.navigation`: cooperative navigation (N = L = 3, T = 50).
- :mod:`.predator_prey`: continuous predator-prey on a 4x4 prey lattice (T = 100).
- :mod:`.multiwalker`: ``pettingzoo[sisl]``'s multiwalker with the paper's preset (T = 500).
- :mod:`.coordination`: coordination games with optima in closed form (issue 22).
- :mod:`.adapter`: :class:`ArrayEnv`, a ParallelEnv as arrays over agents.
- :mod:`.registry`: names and short names -> environments; registers ``vm3ac/<name>``
  with PettingZoo on import.
"""

from vm3ac_ref.envs.adapter import ArrayEnv, StepResult
from vm3ac_ref.envs.coordination import CoordinationEnv, MeetingEnv, OvergenEnv
from vm3ac_ref.envs.multiwalker import MultiwalkerEnv
from vm3ac_ref.envs.navigation import NavigationEnv
from vm3ac_ref.envs.predator_prey import PredatorPreyEnv
from vm3ac_ref.envs.registry import (
    PAPER_ENVS,
    coordination_spec,
    env_names,
    make_array_env,
    make_parallel_env,
)

__all__ = [
    "PAPER_ENVS",
    "ArrayEnv",
    "CoordinationEnv",
    "MeetingEnv",
    "MultiwalkerEnv",
    "NavigationEnv",
    "OvergenEnv",
    "PredatorPreyEnv",
    "StepResult",
    "coordination_spec",
    "env_names",
    "make_array_env",
    "make_parallel_env",
]
