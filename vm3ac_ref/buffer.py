"""The replay buffer D of Algorithm 1 (Appendix C): preallocated ring arrays.

One array per field, allocated once at the full capacity C (``np.zeros``,
whose pages the OS commits only as they are written), with the agents as the
leading axis of per-agent fields so a sampled minibatch is already in the
``(N, B, .)`` layout of :class:`vm3ac_ref.networks.Batch`.  When the buffer
is full the oldest transition is overwritten (a ring).  Sampling is uniform
over the stored transitions, with replacement (decision D-91).
"""

from __future__ import annotations

import numpy as np

from vm3ac_ref._checks import check_float_array, check_shape
from vm3ac_ref.networks import Batch, Dims

# Stored fields in checkpoint order; "truncated" is kept for the record (a
# time-limit end bootstraps, so it never enters a loss).
FIELDS = ("x", "obs", "actions", "rewards", "x_next", "obs_next", "terminated", "truncated")
# Fields whose leading axis is the agent axis N (the sample axis is axis 1).
AGENT_FIELDS = ("obs", "actions", "rewards", "obs_next")


def _field_shapes(capacity: int, dims: Dims) -> dict[str, tuple[int, ...]]:
    """Array shape of every field at capacity C."""
    C, N, O, A, X = capacity, dims.n_agents, dims.obs_dim, dims.act_dim, dims.x_dim
    return {
        "x": (C, X),
        "obs": (N, C, O),
        "actions": (N, C, A),
        "rewards": (N, C),
        "x_next": (C, X),
        "obs_next": (N, C, O),
        "terminated": (C,),
        "truncated": (C,),
    }


class ReplayBuffer:
    """Ring buffer of capacity C over transitions ``(x, o, a, r, x', o', terminated, truncated)``.

    Parameters
    ----------
    capacity : int
        C, the number of transitions kept (``TrainConfig.buffer_size``, 5e5 in table:app1).
    dims : Dims
        N, O, A, X of the environment.
    dtype : str or numpy dtype
        Storage type of every float field (the run's ``VM3ACConfig.dtype``);
        ``add`` converts its inputs to it explicitly (observations of float32
        environments become float64 in a float64 run).  ``terminated`` is
        stored as 1.0 / 0.0 in this dtype, ``truncated`` as bool.
    """

    def __init__(self, capacity: int, dims: Dims, dtype) -> None:
        if int(capacity) < 1:
            raise ValueError(f"ReplayBuffer.capacity: expected >= 1, got {capacity}")
        self.capacity = int(capacity)
        self.dims = dims
        self.dtype = np.dtype(dtype)
        shapes = _field_shapes(self.capacity, dims)
        self.arrays = {
            k: np.zeros(s, dtype=bool if k == "truncated" else self.dtype)
            for k, s in shapes.items()
        }
        self.ptr = 0  # next slot to write
        self.size = 0  # number of stored transitions

    def __len__(self) -> int:
        return self.size

    def _row_shapes(self) -> dict[str, tuple[tuple[int, ...], str]]:
        """Shape and dimension letters of each float field of one transition."""
        N, O, A, X = self.dims.n_agents, self.dims.obs_dim, self.dims.act_dim, self.dims.x_dim
        return {
            "x": ((X,), "X"),
            "obs": ((N, O), "NO"),
            "actions": ((N, A), "NA"),
            "rewards": ((N,), "N"),
            "x_next": ((X,), "X"),
            "obs_next": ((N, O), "NO"),
        }

    def add(self, x, obs, actions, rewards, x_next, obs_next, terminated, truncated) -> None:
        """Store one transition, overwriting the oldest when full.

        Shapes: ``x, x_next (X,)``, ``obs, obs_next (N, O)``, ``actions (N, A)``,
        ``rewards (N,)``; ``terminated``, ``truncated`` are bools.  Values must
        be finite floats (ValueError naming the field otherwise).
        """
        row = dict(x=x, obs=obs, actions=actions, rewards=rewards, x_next=x_next, obs_next=obs_next)
        for k, (shape, letters) in self._row_shapes().items():
            check_float_array(np.asarray(row[k]), k)
            check_shape(np.asarray(row[k]), k, shape, letters)
        i = self.ptr
        for k, v in row.items():
            if k in AGENT_FIELDS:
                self.arrays[k][:, i] = v
            else:
                self.arrays[k][i] = v
        self.arrays["terminated"][i] = 1.0 if terminated else 0.0
        self.arrays["truncated"][i] = bool(truncated)
        self.ptr = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, rng: np.random.Generator, batch_size: int) -> Batch:
        """A minibatch of B transitions drawn uniformly with replacement (D-91).

        One call ``rng.integers(0, size, B)`` draws the indices, so the batch
        is a pure function of the generator state and the stored data.
        """
        if self.size == 0:
            raise ValueError("ReplayBuffer.sample: the buffer is empty")
        if int(batch_size) < 1:
            raise ValueError(f"ReplayBuffer.sample: batch_size expected >= 1, got {batch_size}")
        idx = rng.integers(0, self.size, size=int(batch_size))  # (B,) D-91
        a = self.arrays
        return Batch(
            x=a["x"][idx],  # (B, X)
            obs=a["obs"][:, idx],  # (N, B, O)
            actions=a["actions"][:, idx],  # (N, B, A)
            rewards=a["rewards"][:, idx],  # (N, B)
            x_next=a["x_next"][idx],  # (B, X)
            obs_next=a["obs_next"][:, idx],  # (N, B, O)
            terminated=a["terminated"][idx],  # (B,)
        )

    # ------------------------------------------------------------- checkpoints
    def to_arrays(self) -> dict[str, np.ndarray]:
        """The filled part of every field plus ``capacity``, ``ptr``, ``size`` (for checkpoints).

        Before the ring wraps the filled part is slots ``[0, size)``; after,
        it is every slot, and ``ptr`` says where the oldest one is.
        """
        out = {"capacity": np.array(self.capacity), "ptr": np.array(self.ptr)}
        out["size"] = np.array(self.size)
        for k, v in self.arrays.items():
            out[k] = v[:, : self.size].copy() if k in AGENT_FIELDS else v[: self.size].copy()
        return out

    @classmethod
    def from_arrays(cls, arrays, dims: Dims, dtype) -> ReplayBuffer:
        """Inverse of :meth:`to_arrays`: a buffer bitwise equal to the saved one."""
        buf = cls(int(arrays["capacity"]), dims, dtype)
        size, ptr = int(arrays["size"]), int(arrays["ptr"])
        if not (0 <= size <= buf.capacity and 0 <= ptr < buf.capacity):
            raise ValueError(f"ReplayBuffer.from_arrays: inconsistent size {size}, ptr {ptr}")
        for k in FIELDS:
            saved = np.asarray(arrays[k])
            target = buf.arrays[k][:, :size] if k in AGENT_FIELDS else buf.arrays[k][:size]
            if saved.shape != target.shape or saved.dtype != target.dtype:
                raise ValueError(
                    f"ReplayBuffer.from_arrays: field {k} expected {target.dtype} "
                    f"{target.shape}, got {saved.dtype} {saved.shape}"
                )
            target[...] = saved
        buf.size, buf.ptr = size, ptr
        return buf
