"""Updates per second: the NumPy reference beside the PyTorch port, same machine, same run.

Both run the same gradient steps (the inputs of one exported golden trace,
replayed in a loop) with one thread each (design.md: one BLAS thread by
default; ``torch.set_num_threads(1)``)::

    python benchmarks/port.py [--env cn3] [--algo vm3ac] [--dtype float64 float32]
                              [--seconds 3] [--set hidden=128,128 batch_size=128]

Prints one row per dtype: reference updates/s, port updates/s and their
ratio.  Without torch the port's column says so (torch is optional).
"""

from __future__ import annotations

import argparse
import importlib.util
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from vm3ac_ref import golden
from vm3ac_ref.algorithms import resolve_config
from vm3ac_ref.batch import Batch, Noise
from vm3ac_ref.run import default_env_factory, env_dims
from vm3ac_ref.update import TrainState, init_state, update_step

PORT_PATH = Path(__file__).resolve().parents[1] / "examples" / "torch_port" / "port.py"
STEPS = 3  # distinct minibatches in the replayed loop
WARMUP = 2  # untimed steps first (allocation, torch's first-call overheads)


def load_port():
    """The example port as a module, or None when torch is not installed."""
    try:
        import torch  # noqa: F401
    except ImportError:
        return None
    spec = importlib.util.spec_from_file_location("torch_port", PORT_PATH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def rate(step, seconds: float) -> float:
    """Calls of ``step(i)`` per second over at least ``seconds`` (after WARMUP calls)."""
    for i in range(WARMUP):
        step(i)
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        step(n)
        n += 1
    return n / (time.perf_counter() - start)


def reference_rate(trace: golden.Trace, config, dims, seconds: float) -> float:
    """Updates/s of ``update.update_step`` on the trace's minibatches and noise."""
    cfg = config.algo
    inputs = []
    for k in range(STEPS):
        t = {f: trace.tensors[f"update/{k}/batch/{f}"] for f in Batch.__dataclass_fields__}
        z = {f: trace.tensors[f"update/{k}/noise/{f}"] for f in Noise.__dataclass_fields__}
        inputs.append((Batch(**t), Noise(**z)))
    state: list[TrainState] = [init_state(np.random.default_rng(config.train.seed), dims, cfg)]

    def step(i: int) -> None:
        batch, noise = inputs[i % STEPS]
        state[0] = update_step(state[0], batch, noise, cfg, dims)[0]

    return rate(step, seconds)


def port_rate(port, stem: Path, seconds: float) -> float:
    """Updates/s of the port's ``Port.step`` (no recording) on the same inputs."""
    manifest, arrays = port.read_reference(stem)
    p = port.Port(manifest, arrays)
    prefixes = port.update_prefixes(manifest)
    return rate(lambda i: p.step(prefixes[i % len(prefixes)], record=False), seconds)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="cn3")
    ap.add_argument("--algo", default="vm3ac")
    ap.add_argument("--dtype", nargs="+", default=["float64", "float32"])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--set", nargs="+", default=[], metavar="FIELD=VALUE")
    ap.add_argument("--out", default="/tmp/vm3ac_port_bench", help="where the trace is written")
    args = ap.parse_args(argv)
    port = load_port()
    if port is not None:
        import torch

        torch.set_num_threads(1)
    sets = dict(pair.split("=", 1) for pair in args.set)
    print(f"updates/s on this machine ({args.env}, {args.algo}, one thread each)")
    print(f"{'dtype':<8} {'reference':>10} {'port':>10} {'port/ref':>9}  config")
    for dtype in args.dtype:
        config = resolve_config(args.env, args.algo, sets | {"dtype": dtype})
        env = default_env_factory(config)
        dims = env_dims(env)
        env.close()
        trace = golden.export_update_trace(config, dims, STEPS)
        stem = Path(args.out) / dtype
        golden.write_trace(trace, stem)
        with threadpool_limits(limits=1, user_api="blas"):
            ref = reference_rate(trace, config, dims, args.seconds)
            ported = port_rate(port, stem, args.seconds) if port is not None else float("nan")
        shown = "no torch" if port is None else f"{ported:10.1f}"
        ratio = "-" if port is None else f"{ported / ref:9.2f}"
        about = f"hidden {config.algo.hidden}, B {config.algo.batch_size}"
        print(f"{dtype:<8} {ref:10.1f} {shown:>10} {ratio:>9}  {about}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
