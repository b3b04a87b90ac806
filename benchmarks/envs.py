"""Environment steps per second: our cooperative navigation beside mpe2's simple_spread.

Both are driven through the same PettingZoo ParallelEnv API (a dict of actions
in, five dicts out) with the same pre-drawn forces (mapped onto mpe2's 5-way
continuous action), with the same N, in the same run, interleaved, best of
``--repeats``; episodes of T = 50 steps are reset as they end.  The ArrayEnv
path that the learner uses (arrays in, arrays out) is timed as well.

    python benchmarks/envs.py [--n 3] [--steps 3000] [--repeats 5]

Prints one line per environment with steps/s and the ratio to mpe2.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from threadpoolctl import threadpool_limits

from vm3ac_ref.envs.adapter import ArrayEnv
from vm3ac_ref.envs.navigation import NavigationEnv

#: The speed-up over mpe2 that vectorized NumPy is expected to reach (issue 4).
TARGET_RATIO = 10.0
#: T of the paper's cooperative navigation (Appendix D).
EPISODE_STEPS = 50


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


def measure(n: int, steps: int, repeats: int) -> dict[str, float]:
    """Best-of-``repeats`` steps/s of the three contestants, interleaved in one run."""
    from mpe2 import simple_spread_v4

    forces = np.random.default_rng(0).uniform(-1, 1, (steps, n, 2))  # (S, N, 2)
    ours = NavigationEnv(n_agents=n, n_landmarks=n, max_cycles=EPISODE_STEPS)
    mpe = simple_spread_v4.parallel_env(N=n, continuous_actions=True, max_cycles=EPISODE_STEPS)
    ours_actions = [dict(zip(ours.possible_agents, f, strict=True)) for f in forces]
    mpe_actions = [dict(zip(mpe.possible_agents, f, strict=True)) for f in five_way(forces)]
    array_env = ArrayEnv(NavigationEnv(n_agents=n, n_landmarks=n, max_cycles=EPISODE_STEPS))
    best = {
        "mpe2 simple_spread (ParallelEnv)": 0.0,
        "ours (ParallelEnv)": 0.0,
        "ours (ArrayEnv)": 0.0,
    }
    for _ in range(repeats):
        runs = (
            time_parallel(mpe, mpe_actions),
            time_parallel(ours, ours_actions),
            time_array(array_env, forces),
        )
        best = {k: max(v, r) for (k, v), r in zip(best.items(), runs, strict=True)}
    return best


def main(argv: list[str] | None = None) -> None:
    """Parse arguments, measure, print steps/s and ratios."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=3, help="agents = landmarks (paper: 3)")
    parser.add_argument("--steps", type=int, default=3000, help="steps per timing")
    parser.add_argument("--repeats", type=int, default=5, help="interleaved repeats, best kept")
    args = parser.parse_args(argv)
    with threadpool_limits(limits=1):
        best = measure(args.n, args.steps, args.repeats)
    reference = best["mpe2 simple_spread (ParallelEnv)"]
    print(f"cooperative navigation, N = L = {args.n}, {args.steps} steps, best of {args.repeats}")
    for name, rate in best.items():
        print(f"  {name:34s} {rate:10.0f} steps/s   x{rate / reference:5.1f}")
    ratio = best["ours (ParallelEnv)"] / reference
    verdict = "meets" if ratio >= TARGET_RATIO else "does NOT meet"
    print(f"  same-API ratio {ratio:.1f}: {verdict} the {TARGET_RATIO:.0f}x target")


if __name__ == "__main__":
    main()
