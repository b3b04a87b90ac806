"""Build an environment from a name: ours, the paper's presets, or any PettingZoo ParallelEnv.

Names accepted by :func:`make_parallel_env` and :func:`make_array_env` (D-58):

- a registry name: ``navigation``, ``navigation-n3``, ``predator-prey``,
  ``predator-prey-n2-c2``, ``predator-prey-n3-c1``, ``predator-prey-n4-c2``,
  ``multiwalker``, ``multiwalker-n2``, ``multiwalker-n3``, ``multiwalker-n4``;
  the coordination games of :mod:`vm3ac_ref.envs.coordination` (issue 22):
  ``coordination-n2``, ``coordination-n3`` (pick a side together, one step),
  ``coordination-n2-t10``, ``coordination-n3-t10`` (the same repeated T = 10 steps),
  ``overgen-n2``, ``overgen-n3`` (relative overgeneralization, one step),
  ``meeting-n2`` (meet at one of two goals, 2-D actions, one step);
  :func:`coordination_spec` gives their optima, tolerances and discretisation;
- a short name of the paper's settings (:data:`PAPER_ENVS`): ``cn3``, ``pp2``,
  ``pp3``, ``pp4``, ``mw2``, ``mw3``, ``mw4``;
- ``"module:attr"``: an importable ParallelEnv factory (a callable, or a module
  with a ``parallel_env``), e.g. ``"mpe2:simple_spread_v4"`` or
  ``"mpe2.simple_spread_v4:parallel_env"``, called with the keyword arguments;
- a PettingZoo registry id such as ``"sisl/multiwalker-v10"`` or
  ``"mpe/simple_spread-v4"`` (built with ``pettingzoo.make``).

Keyword arguments override a preset's.  Importing this module registers every
registry and short name with PettingZoo as ``"vm3ac/<name>"``
(``pettingzoo.register``, present in pettingzoo 1.28), so
``pettingzoo.make("parallel", "vm3ac/pp3")`` works too.
"""

from __future__ import annotations

import importlib
from types import ModuleType

import pettingzoo
from pettingzoo import ParallelEnv

from vm3ac_ref.coordination import CoordinationSpec
from vm3ac_ref.envs.adapter import ArrayEnv

#: The paper's settings by short name -> registry name (Appendix D).
PAPER_ENVS: dict[str, str] = {
    "cn3": "navigation-n3",
    "pp2": "predator-prey-n2-c2",
    "pp3": "predator-prey-n3-c1",
    "pp4": "predator-prey-n4-c2",
    "mw2": "multiwalker-n2",
    "mw3": "multiwalker-n3",
    "mw4": "multiwalker-n4",
}

_NAV = "vm3ac_ref.envs.navigation"
_PP = "vm3ac_ref.envs.predator_prey"
_MW = "vm3ac_ref.envs.multiwalker"
_CO = "vm3ac_ref.envs.coordination"

#: Registry name -> (module of the environment, preset keyword arguments).
REGISTRY: dict[str, tuple[str, dict]] = {
    "navigation": (_NAV, {}),
    "navigation-n3": (_NAV, {"n_agents": 3, "n_landmarks": 3, "max_cycles": 50}),
    "predator-prey": (_PP, {}),
    "predator-prey-n2-c2": (_PP, {"n_predators": 2, "capture_needed": 2, "max_cycles": 100}),
    "predator-prey-n3-c1": (_PP, {"n_predators": 3, "capture_needed": 1, "max_cycles": 100}),
    "predator-prey-n4-c2": (_PP, {"n_predators": 4, "capture_needed": 2, "max_cycles": 100}),
    "multiwalker": (_MW, {}),
    "multiwalker-n2": (_MW, {"n_walkers": 2, "max_cycles": 500}),
    "multiwalker-n3": (_MW, {"n_walkers": 3, "max_cycles": 500}),
    "multiwalker-n4": (_MW, {"n_walkers": 4, "max_cycles": 500}),
    "coordination-n2": (_CO, {"game": "coordination", "n_agents": 2, "max_cycles": 1}),
    "coordination-n3": (_CO, {"game": "coordination", "n_agents": 3, "max_cycles": 1}),
    "coordination-n2-t10": (_CO, {"game": "coordination", "n_agents": 2, "max_cycles": 10}),
    "coordination-n3-t10": (_CO, {"game": "coordination", "n_agents": 3, "max_cycles": 10}),
    "overgen-n2": (_CO, {"game": "overgen", "n_agents": 2, "max_cycles": 1}),
    "overgen-n3": (_CO, {"game": "overgen", "n_agents": 3, "max_cycles": 1}),
    "meeting-n2": (_CO, {"game": "meeting", "n_agents": 2, "max_cycles": 1}),
}

#: Namespace of our environments in PettingZoo's registry.
NAMESPACE = "vm3ac"


def env_names() -> list[str]:
    """Every registry name, then every short name of :data:`PAPER_ENVS`."""
    return sorted(REGISTRY) + sorted(PAPER_ENVS)


def make_parallel_env(name: str, **kwargs) -> ParallelEnv:
    """Build a PettingZoo ParallelEnv from a name (see the module docstring).

    Raises
    ------
    ValueError
        On an unknown name, or a factory that does not return a ParallelEnv.
    """
    if not isinstance(name, str):
        raise ValueError(f"name: expected a str, got {type(name).__name__}")
    registry_name = PAPER_ENVS.get(name, name)
    if registry_name in REGISTRY:
        module, preset = REGISTRY[registry_name]
        return importlib.import_module(module).parallel_env(**{**preset, **kwargs})
    if ":" in name:
        factory = _import_factory(name)
        try:
            env = factory(**kwargs)
        except TypeError as error:  # e.g. "math:sqrt": not a factory of this signature
            raise ValueError(
                f"{name!r}: calling it as a ParallelEnv factory failed ({error})"
            ) from error
        return _checked(name, env)
    if "/" in name and hasattr(pettingzoo, "make"):
        return _checked(name, _make_registered(name, kwargs))
    raise ValueError(
        f"unknown environment {name!r}: expected one of {env_names()}, "
        "'module:attr' of a ParallelEnv factory, or a PettingZoo registry id"
    )


def make_array_env(name: str, centralized: str = "auto", **kwargs) -> ArrayEnv:
    """:func:`make_parallel_env`, wrapped in an :class:`ArrayEnv` (x from ``centralized``)."""
    return ArrayEnv(make_parallel_env(name, **kwargs), centralized=centralized)


def coordination_spec(name_or_env, **kwargs) -> CoordinationSpec | None:
    """The :class:`~vm3ac_ref.coordination.CoordinationSpec` of a coordination game, else None.

    Parameters
    ----------
    name_or_env : str, ArrayEnv or pettingzoo.ParallelEnv
        A name as for :func:`make_parallel_env` (a registry name of
        :mod:`vm3ac_ref.envs.coordination` is resolved without side effects; the paper's
        environments give None without being built), or a built environment.
    **kwargs
        With a name: the environment's keyword arguments (e.g. a run's ``env_kwargs``),
        which can change the game (``n_agents``, ``max_cycles``, ``sharpness``, ...).

    Raises
    ------
    ValueError
        On an unknown name, or keyword arguments given with a built environment.
    """
    from vm3ac_ref.envs.coordination import RepeatedGameEnv

    if isinstance(name_or_env, str):
        registry_name = PAPER_ENVS.get(name_or_env, name_or_env)
        if registry_name in REGISTRY and REGISTRY[registry_name][0] != _CO:
            return None
        env = make_parallel_env(name_or_env, **kwargs)
    elif kwargs:
        raise ValueError(f"coordination_spec: keyword arguments {sorted(kwargs)} need a name")
    else:
        env = name_or_env.env if isinstance(name_or_env, ArrayEnv) else name_or_env
    env = getattr(env, "unwrapped", env)
    return env.coordination_spec() if isinstance(env, RepeatedGameEnv) else None


def _import_factory(spec: str):
    """Resolve ``"module:attr"``; a module resolves to its ``parallel_env``."""
    module_name, _, attr = spec.partition(":")
    try:
        obj = importlib.import_module(module_name)
        for part in attr.split("."):
            sub = getattr(obj, part, None)
            obj = sub if sub is not None else importlib.import_module(f"{obj.__name__}.{part}")
    except (ImportError, AttributeError) as error:
        raise ValueError(f"{spec!r}: cannot import it ({error})") from error
    if isinstance(obj, ModuleType):
        obj = getattr(obj, "parallel_env", None)
    if not callable(obj):
        raise ValueError(f"{spec!r}: expected a callable ParallelEnv factory or a module with one")
    return obj


def _make_registered(env_id: str, kwargs: dict) -> ParallelEnv:
    from pettingzoo.env_registry.exceptions import PettingZooRegistryError

    try:
        return pettingzoo.make("parallel", env_id, **kwargs)
    except PettingZooRegistryError as error:
        raise ValueError(f"unknown environment {env_id!r}: {error}") from error


def _checked(name: str, env: object) -> ParallelEnv:
    if not isinstance(env, ParallelEnv):
        raise ValueError(
            f"{name!r} built a {type(env).__name__}, expected a pettingzoo.ParallelEnv "
            "(for an AEC environment use its parallel_env)"
        )
    return env


def register_with_pettingzoo() -> bool:
    """Register every name as ``"vm3ac/<name>"`` (parallel and AEC) with ``pettingzoo.register``.

    Returns False, registering nothing, on a pettingzoo without ``register``
    (before 1.28's registry); :func:`make_parallel_env` is the equivalent there.
    Names already registered are left alone, so calling it twice is harmless.
    """
    register = getattr(pettingzoo, "register", None)
    if register is None:
        return False
    for name in env_names():
        module, preset = REGISTRY[PAPER_ENVS.get(name, name)]
        env_id = f"{NAMESPACE}/{name}"
        for kind, factory in (("parallel", "parallel_env"), ("aec", "env")):
            if env_id not in getattr(pettingzoo, f"{kind}_registry"):
                register(kind, env_id, entry_point=f"{module}:{factory}", kwargs=dict(preset))
    return True


register_with_pettingzoo()
