"""Environment steps per second: our cooperative navigation beside mpe2's simple_spread.

Both are driven through the same PettingZoo ParallelEnv API (a dict of actions
in, five dicts out) with the same pre-drawn forces (mapped onto mpe2's 5-way
continuous action), with the same N, in the same run; episodes of T = 50 steps
are reset as they end.  The ArrayEnv path that the learner uses (arrays in,
arrays out) is timed as well.  A warm-up round is discarded; then each of
``--repeats`` rounds times every contestant once, in alternating order, so a
load spike on the shared machine hits all of them alike.  The rate printed is
the median over the rounds, the ratio the median of the per-round ratios to
mpe2 (with their range), D-161.

    python benchmarks/envs.py [--n 3] [--steps 3000] [--repeats 7]

Prints one line per environment with steps/s and the ratio to mpe2.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from threadpoolctl import threadpool_limits

from vm3ac_ref.envs.adapter import ArrayEnv
from vm3ac_ref.envs.navigation import NavigationEnv

#: The speed-up over mpe2 that vectorized NumPy is expected to reach (issue 4).
TARGET_RATIO = 10.0
#: T of the paper's cooperative navigation (Appendix D).
EPISODE_STEPS = 50
#: Steps of the discarded warm-up round (imports, caches, first allocations).
WARMUP_STEPS = 200
#: The reference contestant every ratio is taken against.
REFERENCE = "mpe2 simple_spread (ParallelEnv)"


def five_way(force: np.ndarray) -> np.ndarray:
    """Forces (S, N, 2) as mpe2's [no-op, -x, +x, -y, +y] actions (S, N, 5), float32."""
    five = np.zeros((*force.shape[:2], 5), dtype=np.float32)  # (S, N, 5)
    five[..., 1], five[..., 2] = np.maximum(-force[..., 0], 0), np.maximum(force[..., 0], 0)
    five[..., 3], five[..., 4] = np.maximum(-force[..., 1], 0), np.maximum(force[..., 1], 0)
    return five


def time_parallel(env, actions: list[dict]) -> float:
    """Steps per second of ``env.step`` over the given action dicts (resets included)."""
    env.reset(seed=0)
    start = time.perf_counter()
    for act in actions:
        if not env.agents:
            env.reset()
        env.step(act)
    return len(actions) / (time.perf_counter() - start)


def time_array(env: ArrayEnv, forces: np.ndarray) -> float:
    """Steps per second of ``ArrayEnv.step`` over forces (S, N, 2) (resets included)."""
    env.reset(seed=0)
    start = time.perf_counter()
    for force in forces:
        if env.step(force).truncated:
            env.reset()
    return len(forces) / (time.perf_counter() - start)


def contestants(n: int, steps: int) -> dict:
    """Name -> function(number of steps) returning steps/s, for the three contestants."""
    from mpe2 import simple_spread_v4

    forces = np.random.default_rng(0).uniform(-1, 1, (steps, n, 2))  # (S, N, 2)
    ours = NavigationEnv(n_agents=n, n_landmarks=n, max_cycles=EPISODE_STEPS)
    mpe = simple_spread_v4.parallel_env(N=n, continuous_actions=True, max_cycles=EPISODE_STEPS)
    ours_actions = [dict(zip(ours.possible_agents, f, strict=True)) for f in forces]
    mpe_actions = [dict(zip(mpe.possible_agents, f, strict=True)) for f in five_way(forces)]
    array_env = ArrayEnv(NavigationEnv(n_agents=n, n_landmarks=n, max_cycles=EPISODE_STEPS))
    return {
        REFERENCE: lambda s: time_parallel(mpe, mpe_actions[:s]),
        "ours (ParallelEnv)": lambda s: time_parallel(ours, ours_actions[:s]),
        "ours (ArrayEnv)": lambda s: time_array(array_env, forces[:s]),
    }


def measure(n: int, steps: int, repeats: int) -> dict[str, list[float]]:
    """Steps/s of every contestant in each of ``repeats`` interleaved rounds (after a warm-up)."""
    runs = contestants(n, steps)
    for run in runs.values():
        run(min(WARMUP_STEPS, steps))
    rates: dict[str, list[float]] = {name: [] for name in runs}
    for r in range(repeats):
        order = list(runs.items()) if r % 2 == 0 else list(runs.items())[::-1]
        for name, run in order:
            rates[name].append(run(steps))
    return rates


def main(argv: list[str] | None = None) -> None:
    """Parse arguments, measure, print median steps/s and median same-round ratios."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=3, help="agents = landmarks (paper: 3)")
    parser.add_argument("--steps", type=int, default=3000, help="steps per timing")
    parser.add_argument("--repeats", type=int, default=7, help="interleaved rounds")
    args = parser.parse_args(argv)
    with threadpool_limits(limits=1):
        rates = measure(args.n, args.steps, args.repeats)
    print(
        f"cooperative navigation, N = L = {args.n}, {args.steps} steps, "
        f"median of {args.repeats} interleaved rounds"
    )
    ratios = {}
    for name, values in rates.items():
        ratios[name] = [v / m for v, m in zip(values, rates[REFERENCE], strict=True)]
        low, high = min(ratios[name]), max(ratios[name])
        print(
            f"  {name:34s} {statistics.median(values):10.0f} steps/s   "
            f"x{statistics.median(ratios[name]):5.1f}  (rounds x{low:.1f} .. x{high:.1f})"
        )
    ratio = statistics.median(ratios["ours (ParallelEnv)"])
    verdict = "meets" if ratio >= TARGET_RATIO else "does NOT meet"
    print(f"  same-API ratio {ratio:.1f}: {verdict} the {TARGET_RATIO:.0f}x target")


if __name__ == "__main__":
    main()
