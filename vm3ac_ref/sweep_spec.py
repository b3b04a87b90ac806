"""Sweep files: a TOML grid of training runs expanded into named run specifications (D-185).

The format is described in :mod:`vm3ac_ref.sweep`, which plans and executes
what this module expands.  A run's directory name is
``<root>/<env>[-K=v]/<algo>[-axis=value...]/s<seed>``.
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

try:  # Python >= 3.11; tomli is the same parser, a dependency on 3.10 only (D-185)
    import tomllib
except ImportError:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

from vm3ac_ref.algorithms import resolve_config
from vm3ac_ref.run import parse_env_sets

SPEC_KEYS = {"root", "total_steps", "seeds", "envs", "algos", "set", "grid", "env_set", "group"}
GROUP_KEYS = {"envs", "algos", "seeds", "set", "grid", "env_set", "total_steps"}
ENV_AXIS = "env."
# The sweep's own files of run <name>: <root>/_sweep/<name>/{train.log, run.lock}, kept out
# of the run directory, which holds only what vm3ac train writes.
SWEEP_DIR = "_sweep"
# Characters kept as they are in a directory name; others become "_".
NAME_CHARS = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789.,=+-_")


def cli_value(value) -> str:
    """A TOML value as the text ``--set``/``--env-set`` reads back to it.

    Lists become ``a,b`` (``hidden = [64, 64]``); booleans ``True``/``False``
    (both parsers accept them); floats their ``repr``.
    """
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, list | tuple):
        return ",".join(cli_value(v) for v in value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, int | str):
        return str(value)
    raise ValueError(f"sweep: value {value!r}: expected a number, string, boolean or list")


def name_part(text: str) -> str:
    """``text`` with characters outside ``NAME_CHARS`` replaced by ``_`` (a path segment)."""
    return "".join(c if c in NAME_CHARS else "_" for c in text)


def _env_kwargs(pairs: list[str]) -> dict:
    """``--env-set`` pairs as ``vm3ac train`` parses them (D-174)."""
    return parse_env_sets(pairs)


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: what ``vm3ac train`` is given, and where it goes.

    ``sets`` and ``env_sets`` are ``--set`` / ``--env-set`` texts in order;
    ``config`` is the resolved configuration's ``to_dict()``.
    """

    name: str
    out: Path
    aside: Path
    env: str
    algo: str
    seed: int
    total_steps: int
    sets: tuple[tuple[str, str], ...]
    env_sets: tuple[tuple[str, str], ...]
    config: dict = field(compare=False, repr=False)

    def train_argv(self) -> list[str]:
        """Arguments of ``vm3ac train`` for a new run."""
        argv = ["train", "--env", self.env, "--algo", self.algo, "--seed", str(self.seed)]
        argv += ["--steps", str(self.total_steps), "--out", str(self.out), "--quiet"]
        if self.sets:
            argv += ["--set", *(f"{k}={v}" for k, v in self.sets)]
        if self.env_sets:
            argv += ["--env-set", *(f"{k}={v}" for k, v in self.env_sets)]
        return argv

    def resume_argv(self) -> list[str]:
        """Arguments of ``vm3ac train --resume`` up to this spec's ``total_steps``.

        A ``module:attr`` environment is imported on resume only when trusted
        (D-183); the spec names it, as ``--env`` did when the run started.
        """
        argv = ["train", "--resume", str(self.out), "--steps", str(self.total_steps), "--quiet"]
        return argv + ["--trust-env"] * (":" in self.env)


def _as_list(value, key: str) -> list:
    """A TOML list, or a single value as a list of one."""
    return list(value) if isinstance(value, list) else [value]


def _seeds(value) -> list[int]:
    """``seeds = 3`` -> [0, 1, 2]; ``seeds = [4, 7]`` -> [4, 7]."""
    if isinstance(value, int) and not isinstance(value, bool):
        if value < 1:
            raise ValueError(f"sweep: seeds = {value}: expected a count >= 1 or a list")
        return list(range(value))
    seeds = _as_list(value, "seeds")
    if not seeds or not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds):
        raise ValueError(f"sweep: seeds = {value!r}: expected a count or a list of integers")
    return seeds


def _groups(doc: Mapping) -> list[dict]:
    """The spec's grids: each ``[[group]]`` over the top-level defaults, or the top level."""
    unknown = set(doc) - SPEC_KEYS
    if unknown:
        raise ValueError(f"sweep: unknown key(s) {sorted(unknown)}; expected {sorted(SPEC_KEYS)}")
    base = {k: doc[k] for k in GROUP_KEYS if k in doc}
    groups = []
    for i, g in enumerate(doc.get("group", [{}])):
        bad = set(g) - GROUP_KEYS
        if bad:
            raise ValueError(
                f"sweep: group {i}: unknown key(s) {sorted(bad)}; expected {GROUP_KEYS}"
            )
        merged = {**base, **g}
        for table in ("set", "env_set", "grid"):
            merged[table] = {**base.get(table, {}), **g.get(table, {})}
        for key in ("envs", "algos", "seeds", "total_steps"):
            if key not in merged:
                raise ValueError(f"sweep: group {i}: {key!r} is missing")
        groups.append(merged)
    return groups


def _run_name(env: str, algo: str, axes: Sequence[tuple[str, object]], seed: int) -> str:
    """``<env>[-<k>=<v>...]/<algo>[-<axis>=<value>...]/s<seed>`` (module docstring)."""
    env_part = name_part(env) + "".join(
        f"-{name_part(k[len(ENV_AXIS) :])}={name_part(cli_value(v))}"
        for k, v in axes
        if k.startswith(ENV_AXIS)
    )
    algo_part = name_part(algo) + "".join(
        f"-{name_part(k)}={name_part(cli_value(v))}" for k, v in axes if not k.startswith(ENV_AXIS)
    )
    return f"{env_part}/{algo_part}/s{seed}"


def _make_run(root: Path, group: Mapping, env, algo, axes, seed) -> RunSpec:
    """One :class:`RunSpec`, its configuration resolved (and so validated) as the CLI would."""
    sets = {k: cli_value(v) for k, v in group["set"].items()}
    env_sets = {k: cli_value(v) for k, v in group["env_set"].items()}
    for k, v in axes:
        if k.startswith(ENV_AXIS):
            env_sets[k[len(ENV_AXIS) :]] = cli_value(v)
        else:
            sets[k] = cli_value(v)
    for reserved in ("seed", "total_steps", "env", "train.seed", "train.total_steps"):
        if reserved in sets:
            raise ValueError(f"sweep: {reserved!r} is set by the spec's own keys, not by set/grid")
    total = group["total_steps"]
    overrides: dict[str, object] = {**sets, "seed": seed, "total_steps": total}
    if env_sets:
        overrides["env_kwargs"] = _env_kwargs([f"{k}={v}" for k, v in env_sets.items()])
    config = resolve_config(env, algo, overrides, training=True)  # as cli.cmd_train, D-175
    if total % config.train.eval_every:
        raise ValueError(
            f"sweep: total_steps {total} is not a multiple of eval_every "
            f"{config.train.eval_every} ({env}, {algo}): the last evaluation must be at the end"
        )
    name = _run_name(env, algo, axes, seed)
    return RunSpec(
        name,
        root / name,
        root / SWEEP_DIR / name,
        env,
        algo,
        int(seed),
        int(total),
        tuple(sets.items()),
        tuple(env_sets.items()),
        json.loads(json.dumps(config.to_dict())),  # as config.json holds it: lists
    )


@dataclass(frozen=True)
class Sweep:
    """An expanded sweep: its runs in spec order, and the names dropped as duplicates."""

    root: Path
    runs: tuple[RunSpec, ...]
    duplicates: tuple[tuple[str, str], ...] = ()


def expand(doc: Mapping, base_dir: Path) -> Sweep:
    """Every run of a parsed sweep file (module docstring), validated before any work."""
    if "root" not in doc or not isinstance(doc["root"], str):
        raise ValueError("sweep: 'root' (the directory of the runs) is missing")
    root = Path(base_dir) / doc["root"]
    by_name: dict[str, RunSpec] = {}
    by_config: dict[str, str] = {}
    duplicates = []
    for group in _groups(doc):
        axes = [[(k, v) for v in _as_list(vals, k)] for k, vals in group["grid"].items()]
        for env, algo, point, seed in itertools.product(
            _as_list(group["envs"], "envs"),
            _as_list(group["algos"], "algos"),
            list(itertools.product(*axes)),
            _seeds(group["seeds"]),
        ):
            run = _make_run(root, group, env, algo, point, seed)
            key = repr(run.config)
            if run.name in by_name:
                if repr(by_name[run.name].config) != key:
                    raise ValueError(
                        f"sweep: two different configurations are both named {run.name}; "
                        "make what differs a grid axis"
                    )
                continue
            if key in by_config:
                duplicates.append((run.name, by_config[key]))
                continue
            by_name[run.name], by_config[key] = run, run.name
    return Sweep(root, tuple(by_name.values()), tuple(duplicates))


def load_spec(path) -> Sweep:
    """Read and expand a sweep file; paths in it are relative to its directory."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"sweep: no spec file {path}")
    with open(path, "rb") as f:
        try:
            doc = tomllib.load(f)
        except tomllib.TOMLDecodeError as e:
            raise ValueError(f"sweep: {path} is not valid TOML: {e}") from None
    return expand(doc, path.parent)
