"""Memory a training configuration needs, checked before the run is allocated (D-184).

:func:`memory_estimate` counts, without allocating anything, the replay
buffer exactly (``buffer.py``'s fields and types), the networks from the
algorithm's ``buffer_layouts`` (parameters, gradients and both Adam moments
of every optimized buffer; a target buffer's parameters) and one batch
(twice every layer's inputs and outputs for ``batch_size`` samples).  It is
a lower bound: an update's temporaries are more.  :func:`check_memory`
refuses a configuration whose estimate exceeds :func:`available_memory`, so
an absurd ``hidden``, ``batch_size`` or ``buffer_size`` is a one-line error
instead of a MemoryError (or the OOM killer) after warm-up.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import numpy as np

# Every optimized network buffer holds parameters, gradients and Adam's two
# moments at once; a target buffer only its parameters.
OPTIMIZED_COPIES, TARGET_COPIES = 4, 1
# A batch keeps each layer's input and output for the backward pass, and the
# backward one array of the same size: at least twice the activations.
BATCH_COPIES = 2


@dataclasses.dataclass(frozen=True)
class MemoryEstimate:
    """Bytes a configuration needs at least: replay buffer, networks, one batch."""

    buffer: int
    networks: int
    batch: int

    @property
    def total(self) -> int:
        """The sum of the three parts."""
        return self.buffer + self.networks + self.batch


def buffer_bytes(capacity: int, dims, dtype) -> int:
    """Exact bytes of a ReplayBuffer of ``capacity`` (buffer.py's fields and types)."""
    f = np.dtype(dtype).itemsize
    N, O, A, X = dims.n_agents, dims.obs_dim, dims.act_dim, dims.x_dim
    floats = 2 * X + 2 * N * O + N * A + N + 1  # x, x', o, o', a, r, terminated
    return int(capacity) * (floats * f + 1 + 8)  # + truncated (bool), latent (int64)


def memory_estimate(config, dims) -> MemoryEstimate:
    """What ``config`` (a RunConfig) needs at least for environment dims ``dims``.

    The buffer exactly; the networks from the algorithm's ``buffer_layouts``
    (parameters, gradients and two Adam moments of each optimized buffer, the
    target's parameters); a batch as twice the layer inputs and outputs of
    every network for ``batch_size`` samples.  No allocation happens here.
    """
    from vm3ac_ref.algorithms import algorithm_for

    cfg = config.algo
    f = np.dtype(cfg.dtype).itemsize
    layouts = algorithm_for(cfg).module.buffer_layouts(dims, cfg)
    nets = acts = 0
    for name, shapes in layouts.items():
        n_params = sum(math.prod(s) for s in shapes.values())
        nets += n_params * (TARGET_COPIES if name == "target" else OPTIMIZED_COPIES)
        if name != "target":
            acts += sum(s[0] * (s[1] + s[2]) for s in shapes.values() if len(s) == 3)
    return MemoryEstimate(
        buffer=buffer_bytes(config.train.buffer_size, dims, cfg.dtype),
        networks=nets * f,
        batch=BATCH_COPIES * cfg.batch_size * acts * f,
    )


def _meminfo_available(path: str = "/proc/meminfo") -> int | None:
    try:
        with open(path, encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def _cgroup_available() -> int | None:
    """memory.max - memory.current of this process's cgroup (v2), if limited."""
    try:
        with open("/proc/self/cgroup", encoding="ascii") as fh:
            rel = fh.read().strip().split("::", 1)[1]
        base = Path("/sys/fs/cgroup") / rel.lstrip("/")
        limit = (base / "memory.max").read_text().strip()
        if limit == "max":
            return None
        return int(limit) - int((base / "memory.current").read_text())
    except (OSError, ValueError, IndexError):
        return None


def available_memory() -> tuple[int | None, str]:
    """Bytes this process may still allocate and where the number comes from."""
    candidates = [(_meminfo_available(), "MemAvailable in /proc/meminfo")]
    candidates.append((_cgroup_available(), "the cgroup's memory.max"))
    if candidates[0][0] is None:
        try:
            pages = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            pages = None
        candidates.append((pages, "os.sysconf available pages"))
    known = [(b, s) for b, s in candidates if b is not None]
    return min(known) if known else (None, "unknown")


def _gib(n: int) -> str:
    return f"{n / 2**30:.3g} GiB"


def check_memory(config, dims, available: int | None = None) -> MemoryEstimate:
    """ValueError when :func:`memory_estimate` exceeds the memory available; else the estimate."""
    est = memory_estimate(config, dims)
    source = "given"
    if available is None:
        available, source = available_memory()
    if available is not None and est.total > available:
        a, t = config.algo, config.train
        raise ValueError(
            f"the configuration needs at least {_gib(est.total)}: replay buffer "
            f"(buffer_size={t.buffer_size}) {_gib(est.buffer)}, networks "
            f"(hidden={tuple(a.hidden)}) {_gib(est.networks)}, a batch "
            f"(batch_size={a.batch_size}) {_gib(est.batch)}; only {_gib(available)} is "
            f"available ({source}); reduce buffer_size, hidden or batch_size"
        )
    return est
