"""Sweep files: a TOML grid of training runs expanded into named run specifications (D-185).

The format is described in :mod:`vm3ac_ref.sweep`, which plans and executes
what this module expands.  A run's directory name is
``<root>/<env>[-K=v]/<algo>[-axis=value...]/s<seed>``.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

try:  # Python >= 3.11; tomli is the same parser, a dependency on 3.10 only (D-185)
    import tomllib
except ImportError:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

from vm3ac_ref.run import FLAG_FIELDS, field_name, run_config_from_args

SPEC_KEYS = {"root", "total_steps", "seeds", "envs", "algos", "set", "grid", "env_set", "group"}
GROUP_KEYS = {"envs", "algos", "seeds", "set", "grid", "env_set", "total_steps"}
ENV_AXIS = "env."
# The sweep's own files of run <name>: <root>/_sweep/<name>/{train.log, run.lock}, kept out
# of the run directory, which holds only what vm3ac train writes.
SWEEP_DIR = "_sweep"
# At most this many runs in one sweep, counted before any is built (D-205).
MAX_RUNS = 10_000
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
    raise ValueError(f"value {value!r}: expected a number, string, boolean or list")


def name_part(text: str) -> str:
    """``text`` with characters outside ``NAME_CHARS`` replaced by ``_`` (a path segment)."""
    return "".join(c if c in NAME_CHARS else "_" for c in text)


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

    def resume_argv(self, steps: int | None = None) -> list[str]:
        """Arguments of ``vm3ac train --resume`` up to ``steps`` (default: ``total_steps``).

        A ``module:attr`` environment is imported on resume only when trusted
        (D-183); the spec names it, as ``--env`` did when the run started.
        """
        steps = self.total_steps if steps is None else steps
        argv = ["train", "--resume", str(self.out), "--steps", str(steps), "--quiet"]
        return argv + ["--trust-env"] * (":" in self.env)


def _where(group: int | None) -> str:
    """``""`` for the top level of a spec, ``"group i: "`` for its i-th ``[[group]]``."""
    return "" if group is None else f"group {group}: "


def _count(value, key: str, where: str) -> int:
    """An integer >= 1 (``total_steps``, a seed count), or a ValueError naming key and value."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{where}{key} = {value!r}: expected an integer >= 1")
    return value


def _names(value, key: str, where: str) -> list[str]:
    """``envs`` / ``algos``: a string or a non-empty list of strings (D-205)."""
    names = value if isinstance(value, list) else [value]
    if not names or not all(isinstance(n, str) and n for n in names):
        what = "environment" if key == "envs" else "algorithm"
        raise ValueError(
            f"{where}{key} = {value!r}: expected a name or a list of at least one {what} name"
        )
    return names


def _n_seeds(value, where: str) -> int:
    """How many seeds ``seeds`` names, counted without building the list (D-205)."""
    if isinstance(value, list):
        if not value or not all(isinstance(s, int) and not isinstance(s, bool) for s in value):
            raise ValueError(
                f"{where}seeds = {value!r}: expected a count >= 1 or a non-empty list of integers"
            )
        return len(value)
    if isinstance(value, int) and not isinstance(value, bool) and value < 1:
        raise ValueError(f"{where}seeds = {value}: expected a count >= 1 or a list")
    return _count(value, "seeds", where)


def _seeds(value) -> list[int]:
    """``seeds = 3`` -> [0, 1, 2]; ``seeds = [4, 7]`` -> [4, 7] (validated by :func:`_n_seeds`)."""
    return list(value) if isinstance(value, list) else list(range(value))


def _table(value, key: str, where: str) -> dict:
    """``[set]``, ``[env_set]``: a table of ``name = value`` with values ``cli_value`` can write."""
    if not isinstance(value, dict):
        raise ValueError(f"{where}{key} = {value!r}: expected a table of name = value")
    for name, v in value.items():
        try:
            cli_value(v)
        except ValueError:
            raise ValueError(
                f"{where}{key}.{name} = {v!r}: expected a number, string, boolean or list"
            ) from None
    return value


def _grid(value, where: str) -> dict[str, list]:
    """``[grid]``: a table of axes, each a non-empty list of values (a single value: one)."""
    if not isinstance(value, dict):
        raise ValueError(f"{where}grid = {value!r}: expected a table of name = [values]")
    axes = {}
    for name, values in value.items():
        axes[name] = values if isinstance(values, list) else [values]
        if not axes[name]:
            raise ValueError(f"{where}grid.{name} = []: expected at least one value")
        for v in axes[name]:
            _table({name: v}, "grid", where)
    return axes


def _checked(part: Mapping, where: str) -> dict:
    """The keys of the top level or of one group, each of its type (D-205)."""
    out = dict(part)
    if "total_steps" in part:
        out["total_steps"] = _count(part["total_steps"], "total_steps", where)
    for key in ("envs", "algos"):
        if key in part:
            out[key] = _names(part[key], key, where)
    if "seeds" in part:
        _n_seeds(part["seeds"], where)
    for key in ("set", "env_set"):
        if key in part:
            out[key] = _table(part[key], key, where)
    if "grid" in part:
        out["grid"] = _grid(part["grid"], where)
    return out


def _groups(doc: Mapping) -> list[dict]:
    """The spec's grids: each ``[[group]]`` over the top-level defaults, or the top level."""
    unknown = set(doc) - SPEC_KEYS
    if unknown:
        raise ValueError(f"unknown key(s) {sorted(unknown)}; expected {sorted(SPEC_KEYS)}")
    base = _checked({k: doc[k] for k in GROUP_KEYS if k in doc}, "")
    listed = doc.get("group", [{}])
    if not isinstance(listed, list) or not all(isinstance(g, dict) for g in listed):
        raise ValueError(f"group = {listed!r}: expected [[group]] tables")
    if not listed:
        raise ValueError("group = []: expected at least one [[group]]")
    groups = []
    for i, g in enumerate(listed):
        bad = set(g) - GROUP_KEYS
        if bad:
            raise ValueError(
                f"group {i}: unknown key(s) {sorted(bad)}; expected {sorted(GROUP_KEYS)}"
            )
        merged = {**base, **_checked(g, _where(i))}
        for table in ("set", "env_set", "grid"):
            merged[table] = {**base.get(table, {}), **g.get(table, {})}
        for key in ("envs", "algos", "seeds", "total_steps"):
            if key not in merged:
                raise ValueError(f"group {i}: {key!r} is missing")
        _one_name_per_field(merged, _where(i) if "group" in doc else "")
        groups.append(merged)
    return groups


def _one_name_per_field(group: Mapping, where: str) -> None:
    """ValueError when two keys of ``[set]``/``[grid]`` (or ``[env_set]``/``env.K`` axes) name
    one field, or a key names a field the spec's own keys set (D-204)."""
    fields: dict[str, str] = {}  # field -> "[table] key" that set it
    env_args: dict[str, str] = {}
    keyed = [("set", k) for k in group["set"]] + [("grid", k) for k in group["grid"]]
    for table, key in keyed + [("env_set", k) for k in group["env_set"]]:
        if table == "env_set" or key.startswith(ENV_AXIS):
            name, seen = (key[len(ENV_AXIS) :] if table == "grid" else key), env_args
        else:
            name, seen = field_name(key), fields
            if name in FLAG_FIELDS:
                raise ValueError(
                    f"{where}[{table}] {key}: {name!r} is set by the spec's own keys "
                    "(envs, algos, seeds, total_steps), not by set/grid"
                )
        label = f"[{table}] {key}"
        if name in seen:
            raise ValueError(
                f"{where}{seen[name]} and {label} name one field ({name}); give it once"
            )
        seen[name] = label


def _size(groups: Sequence[Mapping]) -> int:
    """The number of runs the groups expand to, counted before anything is built (D-205)."""
    total, parts = 0, []
    for i, g in enumerate(groups):
        points = math.prod(len(v) for v in g["grid"].values())
        n = len(g["envs"]) * len(g["algos"]) * points * _n_seeds(g["seeds"], _where(i))
        parts.append(
            f"{len(g['envs'])} envs x {len(g['algos'])} algos x {points} grid points x "
            f"{_n_seeds(g['seeds'], _where(i))} seeds"
        )
        total += n
    if total > MAX_RUNS:
        raise ValueError(
            f"the spec expands to {total} runs ({'; '.join(parts)}); at most {MAX_RUNS} "
            "runs in one sweep (D-205): split it into several sweep files"
        )
    return total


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
    name = f"{env_part}/{algo_part}/s{seed}"
    if any(part in ("", ".", "..") for part in name.split("/")):
        raise ValueError(
            f"run {name!r}: its directory would not be inside root (a name part is "
            f"{env_part!r} or {algo_part!r}); expected environment and algorithm names"
        )
    return name


def _make_run(root: Path, group: Mapping, env, algo, axes, seed) -> RunSpec:
    """One :class:`RunSpec`, configured by the function ``vm3ac train`` uses (D-203).

    Its ``--set`` / ``--env-set`` texts are exactly the child's arguments, and
    :func:`vm3ac_ref.run.run_config_from_args` resolves and checks them as
    ``vm3ac train`` does (one name per field, no flag field, the
    environment's name, every field's value).
    """
    sets = {k: cli_value(v) for k, v in group["set"].items()}
    env_sets = {k: cli_value(v) for k, v in group["env_set"].items()}
    for k, v in axes:
        if k.startswith(ENV_AXIS):
            env_sets[k[len(ENV_AXIS) :]] = cli_value(v)
        else:
            sets[k] = cli_value(v)
    total = group["total_steps"]
    name = _run_name(env, algo, axes, seed)
    try:
        config = run_config_from_args(
            env,
            algo,
            [f"{k}={v}" for k, v in sets.items()],
            [f"{k}={v}" for k, v in env_sets.items()],
            total,
            seed,
        )
    except ValueError as e:
        raise ValueError(f"run {name}: {e}") from None
    if total % config.train.eval_every:
        raise ValueError(
            f"run {name}: total_steps {total} is not a multiple of eval_every "
            f"{config.train.eval_every}: the last evaluation must be at the end"
        )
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
    """Every run of a parsed sweep file (module docstring), validated before any work.

    Every key is checked for its type, and the number of runs counted, before
    any run is built (D-205); every run is configured as ``vm3ac train``
    configures it (D-203).  A spec that selects no run is an error.
    """
    if not isinstance(doc.get("root"), str) or not doc["root"]:
        got = f" (got {doc['root']!r})" if "root" in doc else ""
        raise ValueError(f"'root' (the directory of the runs, a string) is missing{got}")
    root = Path(base_dir) / doc["root"]
    groups = _groups(doc)
    _size(groups)
    by_name: dict[str, RunSpec] = {}
    by_config: dict[str, str] = {}
    duplicates = []
    for group in groups:
        axes = [[(k, v) for v in vals] for k, vals in group["grid"].items()]
        for env, algo, point, seed in itertools.product(
            group["envs"], group["algos"], list(itertools.product(*axes)), _seeds(group["seeds"])
        ):
            run = _make_run(root, group, env, algo, point, seed)
            key = repr(run.config)
            if run.name in by_name:
                if repr(by_name[run.name].config) != key:
                    raise ValueError(
                        f"two different configurations are both named {run.name}; "
                        "make what differs a grid axis"
                    )
                continue
            if key in by_config:
                duplicates.append((run.name, by_config[key]))
                continue
            by_name[run.name], by_config[key] = run, run.name
    return Sweep(root, tuple(by_name.values()), tuple(duplicates))


def load_spec(path) -> Sweep:
    """Read and expand a sweep file; paths in it are relative to its directory.

    Every error is one ValueError naming the file, then the group, key and
    value or the run (D-205).
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"sweep: no spec file {path}")
    try:
        with open(path, "rb") as f:
            doc = tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: not valid TOML: {e}") from None
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not UTF-8 text ({e})") from None
    try:
        return expand(doc, path.parent)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
