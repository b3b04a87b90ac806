"""Update steps per second of VM3-AC, and the fraction of this machine's matmul rate they reach.

For each environment (dims from ``vm3ac_ref.envs.registry.make_array_env``,
else the constants below) and dtype, at batch B = 128 with the paper's
networks (two hidden layers of 128, Appendix E), with ONE BLAS thread
(``threadpoolctl.threadpool_limits(1)``, design.md):

* ``updates/s``: median over ``--repeats`` timed calls of ``update.update_step``
  (CPU time of the process, ``time.process_time``: the machine may be shared);
* ``MFLOP``: the step's matrix-product FLOPs, counted exactly by wrapping
  ``np.matmul`` during one step (``2 m k n`` per product, batch included;
  the elementwise work is not counted);
* ``ref GFLOP/s``: the median rate of batched ``(N, 128, 128) @ (N, 128, 128)``
  products of the same dtype, timed in the same run, interleaved with the steps;
* ``fraction`` = (MFLOP / step time) / ref rate -- the share of the machine's
  matmul rate the whole step achieves;
* ``products``: the CPU time of the step's own products inside the step
  (``np.matmul`` timed call by call during separate runs of the step, median
  over steps); ``adam``: the two Adam steps alone.  Together they say what
  limits it;
* ``bound`` = (MFLOP / (products + adam)) / ref rate: the fraction the step would
  reach if everything but its products and its Adam steps took no time.  (An
  earlier version replayed the products alone on fresh operands: that replay
  ran about 35% slower than the same products inside the step, whose operands
  the step has just written, so it understated the bound.)

    python benchmarks/update.py [--envs cn3 mw3] [--repeats 40] [--batch 128]
                                [--allocator both|default|tuned]

``alloc`` (D-154): ``default`` is glibc as it comes; ``tuned`` is
``vm3ac_ref._malloc.tune_allocator`` (D-152, what ``VM3AC_TUNE_MALLOC=1`` does
for training), which stops the allocator from returning freed memory to the
OS, so fresh arrays do not page-fault.  The allocator setting is
process-wide and cannot be undone, so ``both`` (the default) measures
``default`` here and ``tuned`` in a child process.  The target of issue 14
is a fraction >= 0.6 for cn3 float32 with the default allocator.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

import numpy as np
from threadpoolctl import threadpool_limits

from vm3ac_ref._malloc import tune_allocator
from vm3ac_ref.algorithms import resolve_config
from vm3ac_ref.batch import Batch, Dims
from vm3ac_ref.optim import AdamConfig, adam_step
from vm3ac_ref.update import compute_gradients, init_state, sample_noise, update_step

#: Fallback (N, O, A, X) when the environments cannot be built: cn3 = our
#: cooperative navigation with 3 agents and 3 landmarks (x = its state),
#: mw3 = pettingzoo sisl multiwalker with 3 walkers (x = all observations).
FALLBACK_DIMS = {"cn3": (3, 14, 2, 18), "pp3": (3, 54, 2, 29), "mw3": (3, 31, 4, 93)}
TARGET_FRACTION = 0.6  # issue 14: cn3, float32, B = 128, default allocator
REF_SIZE = 128  # the (N, 128, 128) reference product


def env_dims(name: str) -> tuple[Dims, str]:
    """Dims of ``name`` and where they came from."""
    try:
        from vm3ac_ref.envs.registry import make_array_env

        env = make_array_env(name)
        return Dims(env.n_agents, env.obs_dim, env.act_dim, env.x_dim), "registry"
    except Exception as error:  # the benchmark still runs without the environments
        return Dims(*FALLBACK_DIMS[name]), f"constants ({type(error).__name__})"


def random_batch(rng: np.random.Generator, dims: Dims, batch: int, dtype: str) -> Batch:
    """A minibatch of standard-normal data with actions in (-1, 1) and no terminals."""
    N, O, A, X = dims.n_agents, dims.obs_dim, dims.act_dim, dims.x_dim

    def draw(*shape):
        return rng.standard_normal(shape).astype(dtype)

    return Batch(
        x=draw(batch, X),
        obs=draw(N, batch, O),
        actions=rng.uniform(-0.99, 0.99, (N, batch, A)).astype(dtype),
        rewards=draw(N, batch),
        x_next=draw(batch, X),
        obs_next=draw(N, batch, O),
        terminated=np.zeros(batch, dtype),
    )


def matmul_record(step) -> list[tuple[tuple, tuple, int]]:
    """Run ``step()`` once with ``np.matmul`` wrapped: (shape a, shape b, FLOPs) of each product."""
    record, original = [], np.matmul

    def counting(a, b, *args, **kwargs):
        out = original(a, b, *args, **kwargs)
        record.append((a.shape, b.shape, 2 * out.size * a.shape[-1]))
        return out

    np.matmul = counting
    try:
        step()
    finally:
        np.matmul = original
    return record


# CPU time of this process (one BLAS thread): on a shared machine, wall time also counts
# the time spent waiting for a core; on an idle one the two agree.
CLOCK = time.process_time


def median_seconds(fn, repeats: int) -> float:
    """Median CPU time of ``fn()`` over ``repeats`` calls."""
    times = []
    for _ in range(repeats):
        start = CLOCK()
        fn()
        times.append(CLOCK() - start)
    return statistics.median(times)


def _in_step_product_seconds(step, repeats: int) -> float:
    """Median over ``repeats`` steps of the CPU time spent in ``np.matmul`` inside ``step()``."""
    original, spent = np.matmul, [0.0]

    def timed(a, b, *args, **kwargs):
        start = CLOCK()
        out = original(a, b, *args, **kwargs)
        spent[0] += CLOCK() - start
        return out

    per_step = []
    np.matmul = timed
    try:
        for _ in range(repeats):
            spent[0] = 0.0
            step()
            per_step.append(spent[0])
    finally:
        np.matmul = original
    return statistics.median(per_step)


def measure(name: str, dtype: str, batch: int, repeats: int) -> dict:
    """Every number of one benchmark row (see the module docstring)."""
    dims, source = env_dims(name)
    cfg = resolve_config(name, "vm3ac", {"dtype": dtype, "batch_size": batch}).algo
    rng = np.random.default_rng(0)
    state = init_state(rng, dims, cfg)
    data, noise = random_batch(rng, dims, batch, dtype), sample_noise(rng, batch, dims, cfg)
    record = matmul_record(lambda: update_step(state, data, noise, cfg, dims))
    grads, _ = compute_gradients(state, data, noise, cfg, dims)
    ref_a = rng.standard_normal((dims.n_agents, REF_SIZE, REF_SIZE)).astype(dtype)
    steps, refs = [], []
    for _ in range(repeats):  # interleaved, so both see the same machine load
        steps.append(median_seconds(lambda: update_step(state, data, noise, cfg, dims), 1))
        refs.append(median_seconds(lambda: np.matmul(ref_a, ref_a), 5))
    t_step = statistics.median(steps)
    ref_rate = 2 * dims.n_agents * REF_SIZE**3 / statistics.median(refs)
    adam_cfg = AdamConfig(lr=cfg.lr)

    def both_adams():
        for k in grads:
            adam_step(state.params[k].flat, grads[k].flat, state.adam[k], adam_cfg)

    flops = sum(r[2] for r in record)
    row = {
        "env": name,
        "dtype": dtype,
        "dims": dims,
        "source": source,
        "ups": 1.0 / t_step,
        "ms": 1e3 * t_step,
        "mflop": flops / 1e6,
        "ref": ref_rate / 1e9,
        "fraction": flops / t_step / ref_rate,
        "products_ms": 1e3
        * _in_step_product_seconds(lambda: update_step(state, data, noise, cfg, dims), repeats),
        "adam_ms": 1e3 * median_seconds(both_adams, repeats),
    }
    row["bound"] = flops / (1e-3 * (row["products_ms"] + row["adam_ms"])) / ref_rate
    return row


def format_row(r: dict, alloc: str) -> str:
    """One printed line of :func:`measure`'s numbers."""
    d = r["dims"]
    numbers = (
        f"{r['env']:5} {r['dtype']:8} {alloc:7} {r['ups']:9.1f} {r['ms']:6.2f} {r['mflop']:6.1f} "
        f"{r['ref']:8.1f} {r['fraction']:8.2f} {r['products_ms']:11.2f} {r['adam_ms']:7.2f} "
        f"{r['bound']:5.2f}"
    )
    return f"{numbers}  ({d.n_agents}, {d.obs_dim}, {d.act_dim}, {d.x_dim}) from {r['source']}"


def main(argv=None) -> None:
    """Parse the arguments, print one row per (environment, dtype)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--envs", nargs="+", default=["cn3", "pp3", "mw3"], choices=sorted(FALLBACK_DIMS)
    )
    parser.add_argument("--dtypes", nargs="+", default=["float32", "float64"])
    parser.add_argument("--batch", type=int, default=128)
    parser.add_argument("--repeats", type=int, default=40)
    parser.add_argument(
        "--allocator", choices=("both", "default", "tuned"), default="both", help="see docstring"
    )
    parser.add_argument("--no-header", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    alloc = "default" if args.allocator == "both" else args.allocator
    if alloc == "tuned" and not tune_allocator():
        raise SystemExit("--allocator tuned: not a glibc system (tune_allocator is a no-op)")
    if not args.no_header:
        print(
            f"{'env':5} {'dtype':8} {'alloc':7} {'updates/s':>9} {'ms':>6} {'MFLOP':>6} "
            f"{'ref GF/s':>8} {'fraction':>8} {'products ms':>11} {'adam ms':>7} {'bound':>5}  "
            "dims (N, O, A, X)"
        )
    with threadpool_limits(1):
        for name in args.envs:
            for dtype in args.dtypes:
                print(format_row(measure(name, dtype, args.batch, args.repeats), alloc), flush=True)
    if args.allocator == "both":
        child = [sys.executable, __file__, "--allocator", "tuned", "--no-header"]
        child += ["--envs", *args.envs, "--dtypes", *args.dtypes]
        child += ["--batch", str(args.batch), "--repeats", str(args.repeats)]
        subprocess.run(child, check=True)
    if not args.no_header:
        print(f"target: fraction >= {TARGET_FRACTION} for cn3 float32 at batch 128 (issue 14)")


if __name__ == "__main__":
    main()
