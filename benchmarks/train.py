"""End-to-end training speed: environment steps per second of ``vm3ac train`` and where a step goes.

For each environment (cn3, pp3, mw3), algorithm (VM3-AC, MA-SAC) and dtype,
``vm3ac_ref.train.train`` runs with the paper's networks and batch
(Appendix E presets, two hidden layers of 128, B = 128), ONE BLAS thread and
one gradient step per environment step, for ``--warmup`` random-action
steps then ``--steps`` training steps.  Time is split exclusively between:

* ``update``: the gradient steps (``update_step_recorded`` of the algorithm);
* ``acting``: the policy's actions (``policy_act``) during training;
* ``env``: ``reset`` and ``step`` of the training environment;
* ``buffer``: replay insertion (``add``) and sampling (``draw_indices``, ``gather``);
* ``eval`` / ``ckpt``: one evaluation (``eval_episodes`` episodes, its own
  environment and actions) and one checkpoint, timed once each and charged
  per step at the default intervals (``eval_every``, ``checkpoint_every``),
  as a full-length run pays them;
* ``rest``: everything else of the loop (bookkeeping, checks, noise draws).

``env steps/s`` is the training steps after warm-up over their time plus the
amortized evaluation and checkpoint cost; ``loop %`` is the share of a step
that is neither the update nor the environment (acting, buffer, eval, ckpt,
rest; issue 14 asks for at most 10%).  ``ref GF/s`` is the median rate of a
batched ``(3, 128, 128) @ (3, 128, 128)`` product of the dtype, timed in the
same run right after each configuration, so rows measured under different
machine load can be compared through ``update steps/s`` relative to it.
Times are the CPU time of the process (``time.process_time``; one BLAS
thread, so this is the work done): on a shared machine wall time also counts
waiting for a core.  Every figure is a median or a same-run ratio.

    python benchmarks/train.py [--quick] [--envs cn3 pp3 mw3] [--algos vm3ac ma-sac]
                               [--dtypes float32 float64] [--steps 400] [--warmup 100]

``--quick`` (a few seconds): cn3 only, 60 training steps.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from vm3ac_ref import algorithms, buffer, train
from vm3ac_ref.algorithms import resolve_config

REF_SIZE = 128
# CPU time of this process (one BLAS thread): on a shared machine, wall time also counts
# the time spent waiting for a core; on an idle one the two agree.
CLOCK = time.process_time
FOLDED = ("eval", "ckpt")  # what runs inside these is charged to them


class Clock:
    """Exclusive time per category: a call inside a timed call pauses its parent."""

    def __init__(self) -> None:
        self.totals: dict[str, float] = {}
        self.stack: list[str] = []
        self.mark = CLOCK()

    def _charge(self, now: float) -> None:
        if self.stack:
            top = self.stack[-1]
            self.totals[top] = self.totals.get(top, 0.0) + now - self.mark
        self.mark = now

    def wrap(self, category: str, fn):
        """``fn`` timed as ``category`` (folded into an enclosing eval or ckpt call)."""

        def timed(*args, **kwargs):
            if self.stack and self.stack[-1] in FOLDED:
                return fn(*args, **kwargs)
            self._charge(CLOCK())
            self.stack.append(category)
            try:
                return fn(*args, **kwargs)
            finally:
                self._charge(CLOCK())
                self.stack.pop()

        return timed


class TimedEnv:
    """An environment whose ``reset`` and ``step`` are charged to ``env``."""

    def __init__(self, env, clock: Clock) -> None:
        self._env = env
        self.reset = clock.wrap("env", env.reset)
        self.step = clock.wrap("env", env.step)

    def __getattr__(self, name):
        return getattr(self._env, name)


def instrumented(clock: Clock, name: str):
    """Patch the loop's calls with timers; returns an undo function."""
    alg = algorithms.ALGORITHMS[name]
    timed_alg = dataclasses.replace(
        alg,
        update_step_recorded=clock.wrap("update", alg.update_step_recorded),
        policy_act=clock.wrap("acting", alg.policy_act),
    )
    patches = [
        (algorithms.ALGORITHMS, name, timed_alg),
        (train, "record_evaluation", clock.wrap("eval", train.record_evaluation)),
        (train, "save_checkpoint", clock.wrap("ckpt", train.save_checkpoint)),
    ]
    for method in ("add", "draw_indices", "gather"):
        fn = getattr(buffer.ReplayBuffer, method)
        patches.append((buffer.ReplayBuffer, method, clock.wrap("buffer", fn)))
    saved = []
    for owner, attr, new in patches:
        if isinstance(owner, dict):
            saved.append((owner, attr, owner[attr]))
            owner[attr] = new
        else:
            saved.append((owner, attr, getattr(owner, attr)))
            setattr(owner, attr, new)

    def undo() -> None:
        for owner, attr, old in reversed(saved):
            if isinstance(owner, dict):
                owner[attr] = old
            else:
                setattr(owner, attr, old)

    return undo


def ref_rate(dtype: str, repeats: int = 30) -> float:
    """Median FLOP/s of the batched ``(3, 128, 128) @ (3, 128, 128)`` product."""
    a = np.random.default_rng(0).standard_normal((3, REF_SIZE, REF_SIZE)).astype(dtype)
    times = []
    for _ in range(repeats):
        start = CLOCK()
        np.matmul(a, a)
        times.append(CLOCK() - start)
    return 2 * 3 * REF_SIZE**3 / statistics.median(times)


def measure(env: str, algo: str, dtype: str, steps: int, warmup: int) -> dict:
    """One row: a short training run, its time split, amortized evaluation and checkpoint."""
    defaults = resolve_config(env, algo).train
    overrides = {
        "dtype": dtype,
        "total_steps": warmup + steps,
        "warmup_steps": warmup,
        "eval_every": 10 * (warmup + steps),  # only the step-0 evaluation, timed once
        "checkpoint_every": 0,  # only the final checkpoint, timed once
        "blas_threads": 1,
    }
    config = resolve_config(env, algo, overrides)
    clock = Clock()
    factory = train.default_env_factory if hasattr(train, "default_env_factory") else None
    if factory is None:
        from vm3ac_ref.run import default_env_factory as factory

    undo = instrumented(clock, config.algo.algo)
    try:
        with tempfile.TemporaryDirectory() as out:
            start = CLOCK()
            train.train(
                config, Path(out) / "run", env_factory=lambda c: TimedEnv(factory(c), clock)
            )
            wall = CLOCK() - start
    finally:
        undo()
    t = clock.totals
    one_eval, one_ckpt = t.get("eval", 0.0), t.get("ckpt", 0.0)
    measured = {k: t.get(k, 0.0) for k in ("update", "acting", "env", "buffer")}
    measured["rest"] = max(wall - sum(t.values()), 0.0)
    # warm-up steps have no update and no policy action: scale the per-step costs by
    # what a training step does (update and acting happen on the `steps` steps only)
    per_step = {
        "update": measured["update"] / steps,
        "acting": measured["acting"] / steps,
        "env": measured["env"] / (warmup + steps),
        "buffer": measured["buffer"] / (warmup + steps),
        "rest": measured["rest"] / (warmup + steps),
        "eval": one_eval / defaults.eval_every,
        "ckpt": one_ckpt / defaults.checkpoint_every if defaults.checkpoint_every else 0.0,
    }
    step_s = sum(per_step.values())
    return {
        "env": env,
        "algo": algo,
        "dtype": dtype,
        "sps": 1.0 / step_s,
        "ups": steps / measured["update"],
        "share": {k: v / step_s for k, v in per_step.items()},
        "ref": ref_rate(dtype) / 1e9,
        "eval_s": one_eval,
        "ckpt_s": one_ckpt,
    }


def format_row(r: dict) -> str:
    s = r["share"]
    loop = 1.0 - s["update"] - s["env"]
    shares = " ".join(f"{100 * s[k]:6.1f}" for k in ("update", "acting", "env", "buffer"))
    shares += " " + " ".join(f"{100 * s[k]:5.1f}" for k in ("eval", "ckpt", "rest"))
    return (
        f"{r['env']:4} {r['algo']:7} {r['dtype']:8} {r['sps']:8.1f} {r['ups']:8.1f} "
        f"{shares} {100 * loop:6.1f} {r['ref']:8.1f}"
    )


HEADER = (
    f"{'env':4} {'algo':7} {'dtype':8} {'steps/s':>8} {'upd/s':>8} "
    f"{'upd%':>6} {'act%':>6} {'env%':>6} {'buf%':>6} {'eval%':>5} {'ckpt%':>5} {'rest%':>5} "
    f"{'loop%':>6} {'ref GF/s':>8}"
)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", nargs="+", default=["cn3", "pp3", "mw3"])
    parser.add_argument("--algos", nargs="+", default=["vm3ac", "ma-sac"])
    parser.add_argument("--dtypes", nargs="+", default=["float32", "float64"])
    parser.add_argument("--steps", type=int, default=400, help="training steps after warm-up")
    parser.add_argument("--warmup", type=int, default=100)
    parser.add_argument("--quick", action="store_true", help="cn3 only, 60 training steps")
    args = parser.parse_args(argv)
    if args.quick:
        args.envs, args.steps, args.warmup = ["cn3"], 60, 30
    print(HEADER, flush=True)
    with threadpool_limits(1):
        for env in args.envs:
            for algo in args.algos:
                for dtype in args.dtypes:
                    row = measure(env, algo, dtype, args.steps, args.warmup)
                    print(format_row(row), flush=True)
    print(
        "loop% = acting + buffer + eval + ckpt + rest (issue 14: at most 10% of a step); "
        "eval and ckpt amortized at the default eval_every and checkpoint_every"
    )


if __name__ == "__main__":
    main()
