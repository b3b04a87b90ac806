"""Command line: ``vm3ac train | evaluate | plot`` (also ``python -m vm3ac_ref``).

::

    vm3ac train --env cn3 --algo vm3ac --steps 200000 --seed 0 --out runs/x \\
                [--set field=value ...] [--quiet]
    vm3ac train --resume runs/x [--steps N] [--env NAME | --trust-env] [--quiet]
    vm3ac train --env mpe2:simple_spread_v4 --env-set continuous_actions=True N=3 ...
    vm3ac evaluate runs/x [--episodes M] [--exec-z zero shared_seed independent]
                          [--eval-action sample|mean] [--eval-seed K]
                          [--env NAME | --trust-env]
    vm3ac plot runs/* --out curves.png [--title T]
    vm3ac golden export | compare ...   (vm3ac_ref.golden)
    vm3ac sweep SPEC.toml [--jobs K] [--backend local|ray] [--dry-run]   (vm3ac_ref.sweep)
    vm3ac report RUN_DIRS_OR_SWEEPS... --out DIR [--action configured|mean|sample]
                 [--baselines FILE]   (vm3ac_ref.report)
    vm3ac baseline --env ENV [--policy random zero script] [--episodes M] [--seed S]
                   (vm3ac_ref.scripted)

``--algo`` is one of ``algorithms.ALGOS``: VM3-AC and its reductions
(``vm3ac``, ``ma-sac``, ``ma-ac``, ``i-sac``, ``vm3ac-z0``), ``maddpg`` and
``maven``.  ``--set`` takes any field of that algorithm's configuration
class (VM3ACConfig, MADDPGConfig or MAVENConfig) or of TrainConfig
(``algo.``/``train.`` prefixes optional), repeatable and with several pairs
per flag: ``--set hidden=16,16 batch_size=32 --set warmup_steps=50``; a
field the algorithm does not have (``z_dim`` for MADDPG) is an error
(D-141), and so is a field given twice (``lr=0.1 algo.lr=0.2``, D-204) or
both by ``--set`` and by its flag (``--env``, ``--algo``, ``--steps``,
``--seed``); ``run.run_config_from_args`` resolves it all, as ``vm3ac sweep``
does for each of its runs (D-203).  ``vm3ac train`` computes in
float32 unless ``--set dtype=float64`` (D-175).
Errors are one line on stderr: configuration, run-directory and file errors
exit with status 2 before any work (D-184); a training run stopped by a
non-finite value exits with status 1; Ctrl-C during training writes a
checkpoint at that step and exits with status 130.  A run directory is
locked while a process trains in it (D-180); a ``module:attr`` environment
named in a checkpoint is imported only when ``--env`` names it again or with
``--trust-env`` (D-183).  ``evaluate`` prints one JSON object
per execution mode on stdout; its ``return`` field says what a return is:
the sum over the episode's steps of the mean reward over agents (D-92).
``--env-set`` values are constructor arguments of the environment, read as
Python literals (bool, int, float, None) or else kept as strings, stored in
``config.json`` and used again by ``evaluate`` and ``--resume`` (D-174).
"""

from __future__ import annotations

import argparse
import json
import sys

from vm3ac_ref.algorithms import ALGOS, resolve_config
from vm3ac_ref.evaluate import EVAL_ACTIONS, EXEC_Z_MODES, RETURN_UNIT
from vm3ac_ref.interrupt import Interrupted
from vm3ac_ref.report import add_subparser as add_report_subparser
from vm3ac_ref.report import cmd_report
from vm3ac_ref.run import FLAG_FIELDS, parse_sets, run_config_from_args  # noqa: F401
from vm3ac_ref.scripted import add_subparser as add_baseline_subparser
from vm3ac_ref.scripted import cmd_baseline
from vm3ac_ref.sweep import add_subparser as add_sweep_subparser
from vm3ac_ref.sweep import cmd_sweep

EXIT_CONFIG = 2
EXIT_STOPPED = 1
EXIT_INTERRUPTED = 130  # 128 + SIGINT, the shell convention
# What to reduce when a command runs out of memory: only a training run's sizes are the
# configuration's (D-208); a sweep's expansion is bounded before it allocates (D-205).
MEMORY_ADVICE = {"train": "; reduce buffer_size, hidden or batch_size"}


def add_trust_argument(parser: argparse.ArgumentParser) -> None:
    """``--trust-env``: build a ``module:attr`` environment named in the run's files (D-183)."""
    parser.add_argument(
        "--trust-env",
        action="store_true",
        dest="trust_env",
        help="import and call the 'module:attr' environment the checkpoint names "
        "(otherwise give it again with --env)",
    )


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``vm3ac``."""
    p = argparse.ArgumentParser(prog="vm3ac", description="VM3-AC reference implementation")
    sub = p.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="train a new run, or resume one")
    t.add_argument("--env", help="environment (cn3, pp2, ..., or a registry name)")
    t.add_argument("--algo", choices=ALGOS, help="algorithm (default vm3ac)")
    t.add_argument("--steps", type=int, help="total environment steps (total_steps)")
    t.add_argument("--seed", type=int, help="root seed")
    t.add_argument("--out", help="run directory to create")
    t.add_argument(
        "--set",
        nargs="+",
        action="extend",
        metavar="FIELD=VALUE",
        default=[],
        help="a field of the algorithm's configuration or of TrainConfig",
    )
    t.add_argument(
        "--env-set",
        nargs="+",
        action="extend",
        metavar="NAME=VALUE",
        default=[],
        dest="env_set",
        help="an environment constructor argument (a Python literal or a string), stored",
    )
    t.add_argument("--resume", metavar="RUN_DIR", help="continue the run in RUN_DIR")
    add_trust_argument(t)
    t.add_argument("--quiet", action="store_true", help="no progress line on stderr")
    e = sub.add_parser("evaluate", help="evaluate a run's checkpoint (decentralized execution)")
    e.add_argument("run_dir")
    e.add_argument("--env", help="the run's environment, given again (D-183)")
    add_trust_argument(e)
    e.add_argument("--episodes", type=int)
    e.add_argument("--exec-z", nargs="+", choices=EXEC_Z_MODES, dest="exec_z")
    e.add_argument("--eval-action", choices=EVAL_ACTIONS, dest="eval_action")
    e.add_argument(
        "--eval-seed",
        type=int,
        dest="eval_seed",
        help="which set of evaluation starts (default: the run's eval_seed, as in evals.csv)",
    )
    g = sub.add_parser("plot", help="learning curves with 95%% t-bands across seeds")
    g.add_argument("run_dirs", nargs="+")
    g.add_argument("--out", required=True, help="PNG file to write")
    g.add_argument("--title")
    add_golden_subparser(sub)
    add_sweep_subparser(sub)
    add_report_subparser(sub)
    add_baseline_subparser(sub)
    return p


def cmd_train(args) -> int:
    """``vm3ac train``: validate everything, then train or resume.

    With ``VM3AC_TUNE_MALLOC=1`` the process's allocator is tuned first
    (speed only, D-152).
    """
    from vm3ac_ref import _malloc, train

    _malloc.tune_allocator_if_asked()
    progress = not args.quiet
    if args.resume:
        given = [f"--{k}" for k in ("algo", "seed", "out") if getattr(args, k) is not None]
        given += ["--set"] * bool(args.set) + ["--env-set"] * bool(args.env_set)
        if given:
            raise ValueError(
                f"--resume continues a run as configured; only --steps may change (got {given})"
            )
        train.resume(
            args.resume, args.steps, progress=progress, env=args.env, trust_env=args.trust_env
        )
        return 0
    if args.env is None or args.out is None:
        raise ValueError("train: --env and --out are required (or --resume RUN_DIR)")
    if args.trust_env:
        raise ValueError("--trust-env: only with --resume (a new run's --env is given already)")
    config = run_config_from_args(  # D-175, D-203: the resolution a sweep applies too
        args.env, args.algo, args.set, args.env_set, args.steps, args.seed
    )
    train.train(config, args.out, progress=progress)
    return 0


def cmd_evaluate(args) -> int:
    """``vm3ac evaluate``: one JSON line per execution mode."""
    from vm3ac_ref.train import evaluate_saved

    for mode in args.exec_z or [None]:
        saved, res, eval_seed = evaluate_saved(
            args.run_dir,
            args.episodes,
            mode,
            args.eval_action,
            args.eval_seed,
            env=args.env,
            trust_env=args.trust_env,
        )
        t = saved.config.train
        record = {
            "run": args.run_dir,
            "step": saved.step,
            "eval_seed": eval_seed,
            "exec_z": mode or t.exec_z,
            "eval_action": args.eval_action or t.eval_action,
            "episodes": int(res.returns.size),
            "return_mean": res.mean,
            "return_std": res.std,
            "return": RETURN_UNIT,
        }
        print(json.dumps(record))
    return 0


def cmd_plot(args) -> int:
    """``vm3ac plot``: one curve per algorithm into a PNG."""
    from vm3ac_ref.plot import plot_runs

    try:
        plot_runs(args.run_dirs, args.out, args.title)
    except ImportError as e:  # matplotlib missing: the message says how to install it
        print(f"vm3ac plot: error: {e}", file=sys.stderr)
        return EXIT_CONFIG
    return 0


# ----------------------------------------------------------------- golden
def add_golden_subparser(subparsers) -> argparse.ArgumentParser:
    """``vm3ac golden export | compare`` (vm3ac_ref.golden, docs/golden-format.md)."""
    from vm3ac_ref.golden.export import STEPS

    g = subparsers.add_parser("golden", help="export / compare golden traces of update steps")
    sub = g.add_subparsers(dest="golden_command", required=True)
    e = sub.add_parser("export", help="write STEM.npz and STEM.json")
    e.add_argument("--out", required=True, help="trace stem (writes STEM.npz and STEM.json)")
    e.add_argument("--env", default="cn3", help="environment / preset (default cn3)")
    e.add_argument("--algo", choices=ALGOS, default="vm3ac")
    e.add_argument("--seed", type=int, default=0, help="root seed (default 0)")
    e.add_argument("--mode", choices=("update", "train"), default="update")
    e.add_argument("--steps", type=int, help=f"K gradient steps, update mode (default {STEPS})")
    e.add_argument("--env-steps", type=int, dest="env_steps", help="environment steps, train mode")
    e.add_argument("--dtype", choices=("float64", "float32"), help="default float64")
    e.add_argument("--set", nargs="+", action="extend", metavar="FIELD=VALUE", default=[])
    c = sub.add_parser("compare", help="compare CANDIDATE with REFERENCE; exit 0 iff all match")
    c.add_argument("reference", help="reference trace (STEM, STEM.npz or STEM.json)")
    c.add_argument("candidate", help="candidate trace (its .npz; a manifest is optional)")
    c.add_argument("--tol", nargs="+", action="extend", default=[], metavar="PATTERN=RTOL,ATOL",
                   help="tolerance for a dtype (float32=1e-3,1e-5) or a kind glob")  # fmt: skip
    c.add_argument("--select", nargs="+", action="extend", default=[], metavar="GLOB",
                   help="compare only tensors whose name matches (e.g. 'update/*')")  # fmt: skip
    c.add_argument("--verbose", action="store_true", help="the whole report also on PASS")
    return g


def golden_command_line(args) -> str:
    """The export command in canonical form (no ``--out``): the manifest's provenance."""
    parts = ["vm3ac golden export", f"--env {args.env}", f"--algo {args.algo}"]
    parts += [f"--seed {args.seed}", f"--mode {args.mode}"]
    parts.append(
        f"--env-steps {args.env_steps}" if args.mode == "train" else f"--steps {args.steps}"
    )
    parts += [f"--dtype {args.dtype}"] if args.dtype else []
    parts += ["--set " + " ".join(args.set)] if args.set else []
    return " ".join(parts)


def cmd_golden_export(args) -> int:
    """``vm3ac golden export``: resolve the configuration, export, write, print the paths."""
    from vm3ac_ref import train
    from vm3ac_ref.golden import export, format

    overrides = {"dtype": "float64"} | parse_sets(args.set) | {"seed": args.seed}
    overrides |= {"dtype": args.dtype} if args.dtype else {}
    config = resolve_config(args.env, args.algo, overrides)
    if args.mode == "train":
        if args.env_steps is None or args.steps is not None:
            raise ValueError("golden export --mode train: give --env-steps (not --steps)")
        command = golden_command_line(args)
        trace, _ = export.export_training_trace(config, args.env_steps, command=command)
    else:
        if args.env_steps is not None:
            raise ValueError("golden export: --env-steps belongs to --mode train")
        args.steps = export.STEPS if args.steps is None else args.steps
        train.check_env_name(config.train.env)
        env = train.default_env_factory(config)
        dims = train.env_dims(env)
        env.close()
        trace = export.export_update_trace(config, dims, args.steps, golden_command_line(args))
    npz, js = format.write_trace(trace, args.out)
    print(f"wrote {npz} and {js}: {len(trace.tensors)} tensors, {trace.meta['steps']} updates")
    return format.EXIT_OK


def cmd_golden_compare(args) -> int:
    """``vm3ac golden compare``: one line on PASS (``--verbose``: the report), the status."""
    from vm3ac_ref.golden.compare import compare_traces, format_report, parse_tol

    cmp = compare_traces(args.reference, args.candidate, parse_tol(args.tol), args.select)
    print(format_report(cmp, verbose=args.verbose))
    return cmp.exit_status


def cmd_golden(args) -> int:
    """``vm3ac golden export | compare`` (D-133: 0 match, 1 mismatch, 2 error)."""
    if args.golden_command == "export":
        return cmd_golden_export(args)
    return cmd_golden_compare(args)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``vm3ac``; returns the exit status."""
    args = build_parser().parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # recorded by golden traces
    commands = {"train": cmd_train, "evaluate": cmd_evaluate, "plot": cmd_plot}
    commands["golden"] = cmd_golden
    commands["sweep"] = cmd_sweep
    commands["report"] = cmd_report
    commands["baseline"] = cmd_baseline
    return run_command(commands[args.command], args)


def run_command(command, args) -> int:
    """``command(args)`` with every expected failure as one line on stderr and its status.

    ValueError (configuration, run directory, file contents), OSError (a file
    that cannot be read or written) and MemoryError exit 2; a non-finite
    stop exits 1; Ctrl-C exits 130, after the checkpoint training writes at
    the step it stopped at (interrupt.Interrupted).
    """
    name = f"vm3ac {args.command}"
    try:
        return command(args)
    except (ValueError, OSError) as e:
        print(f"{name}: error: {one_line(e)}", file=sys.stderr)
        return EXIT_CONFIG
    except MemoryError as e:
        detail = f" ({one_line(e)})" if str(e) else ""
        print(f"{name}: error: out of memory{detail}{MEMORY_ADVICE.get(args.command, '')}",
              file=sys.stderr)  # fmt: skip
        return EXIT_CONFIG
    except FloatingPointError as e:
        print(f"{name}: {one_line(e)}", file=sys.stderr)
        return EXIT_STOPPED
    except Interrupted as e:
        print(f"{name}: {e}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except KeyboardInterrupt:
        print(
            f"{name}: interrupted (Ctrl-C); the last checkpoint, if any, is kept", file=sys.stderr
        )
        return EXIT_INTERRUPTED


def one_line(e: BaseException) -> str:
    """The message of ``e`` on one line (an OSError's own text when it has one)."""
    return " ".join(str(e).split()) or type(e).__name__
