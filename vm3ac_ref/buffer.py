"""The replay buffer D of Algorithm 1 (Appendix C): preallocated ring arrays.

One array per field, allocated once at the full capacity C (``np.zeros``,
whose pages the OS commits only as they are written), with the agents as the
leading axis of per-agent fields so a sampled minibatch is already in the
``(N, B, .)`` layout of :class:`vm3ac_ref.batch.Batch`.  When the buffer
is full the oldest transition is overwritten (a ring).  Sampling is uniform
over the stored transitions, with replacement (decision D-91).

Every transition also keeps the int64 latent of its episode (``latent``):
the categorical ``z`` of MAVEN, drawn once per episode, which its update
reads with the batch; algorithms without an episode latent store
``NO_LATENT`` = -1 (D-143).
"""

from __future__ import annotations

import numpy as np

from vm3ac_ref._checks import check_float_array, check_shape
from vm3ac_ref.batch import Batch, Dims

# Stored fields in checkpoint order; "truncated" is kept for the record (a
# time-limit end bootstraps, so it never enters a loss); "latent" is the
# episode latent (D-143).
FIELDS = (
    "x",
    "obs",
    "actions",
    "rewards",
    "x_next",
    "obs_next",
    "terminated",
    "truncated",
    "latent",
)
# The episode latent stored for algorithms that have none (D-143): not a
# valid category, so it can never be mistaken for one.
NO_LATENT = -1
# Storage types of the fields that are not floats of the run's dtype.
FIXED_DTYPES = {"truncated": np.dtype(bool), "latent": np.dtype(np.int64)}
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
        "latent": (C,),
    }


class ReplayBuffer:
    """Ring buffer of capacity C over transitions ``(x, o, a, r, x', o', done, truncated, k)``.

    Parameters
    ----------
    capacity : int
        C, the number of transitions kept (``TrainConfig.buffer_size``, 5e5 in table:app1).
    dims : Dims
        N, O, A, X of the environment.
    dtype : str or numpy dtype
        Storage type of every float field (the run's algorithm ``dtype``);
        ``add`` converts its inputs to it explicitly (observations of float32
        environments become float64 in a float64 run).  ``terminated`` is
        stored as 1.0 / 0.0 in this dtype, ``truncated`` as bool, the episode
        latent ``k`` as int64 (D-143).
    """

    def __init__(self, capacity: int, dims: Dims, dtype) -> None:
        if int(capacity) < 1:
            raise ValueError(f"ReplayBuffer.capacity: expected >= 1, got {capacity}")
        self.capacity = int(capacity)
        self.dims = dims
        self.dtype = np.dtype(dtype)
        shapes = _field_shapes(self.capacity, dims)
        self.arrays = {
            k: np.zeros(s, dtype=FIXED_DTYPES.get(k, self.dtype)) for k, s in shapes.items()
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

    def add(
        self,
        x,
        obs,
        actions,
        rewards,
        x_next,
        obs_next,
        terminated,
        truncated,
        latent: int = NO_LATENT,
    ) -> None:
        """Store one transition, overwriting the oldest when full.

        Shapes: ``x, x_next (X,)``, ``obs, obs_next (N, O)``, ``actions (N, A)``,
        ``rewards (N,)``; ``terminated``, ``truncated`` are bools; ``latent`` is
        the int episode latent (``NO_LATENT`` = none, D-143).  Values must be finite
        floats (ValueError naming the field otherwise).
        """
        if isinstance(latent, bool) or not isinstance(latent, int | np.integer):
            raise ValueError(f"latent: expected an int episode latent, got {latent!r}")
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
        self.arrays["latent"][i] = latent
        self.ptr = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def draw_indices(self, rng: np.random.Generator, batch_size: int) -> np.ndarray:
        """The slots of a minibatch: one call ``rng.integers(0, size, B)`` (D-91), ``(B,)``."""
        if self.size == 0:
            raise ValueError("ReplayBuffer.sample: the buffer is empty")
        if int(batch_size) < 1:
            raise ValueError(f"ReplayBuffer.sample: batch_size expected >= 1, got {batch_size}")
        return rng.integers(0, self.size, size=int(batch_size))  # (B,) D-91

    def gather(self, idx: np.ndarray) -> Batch:
        """The transitions at slots ``idx (B,)`` in the layout of :class:`Batch`."""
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

    def sample(self, rng: np.random.Generator, batch_size: int) -> Batch:
        """A minibatch of B transitions drawn uniformly with replacement (D-91).

        One call ``rng.integers(0, size, B)`` draws the indices, so the batch
        is a pure function of the generator state and the stored data.
        """
        return self.gather(self.draw_indices(rng, batch_size))

    def sample_with_latent(
        self, rng: np.random.Generator, batch_size: int
    ) -> tuple[Batch, np.ndarray]:
        """:meth:`sample` and the episode latents ``(B,)`` of the same transitions (D-143).

        The indices are the same single draw, so the batch equals
        ``sample`` from the same generator state.
        """
        idx = self.draw_indices(rng, batch_size)  # (B,)
        return self.gather(idx), self.arrays["latent"][idx]  # Batch, (B,)

    # ------------------------------------------------------------- checkpoints
    def to_arrays(self) -> dict[str, np.ndarray]:
        """The filled part of every field plus ``capacity``, ``ptr``, ``size`` (for checkpoints).

        Before the ring wraps the filled part is slots ``[0, size)``; after,
        it is every slot, and ``ptr`` says where the oldest one is.  The
        fields are views of the buffer, not copies (a checkpoint streams them
        to disk, issue 13 item 13): use them before the buffer changes.
        """
        out = {"capacity": np.array(self.capacity), "ptr": np.array(self.ptr)}
        out["size"] = np.array(self.size)
        for k, v in self.arrays.items():
            out[k] = v[:, : self.size] if k in AGENT_FIELDS else v[: self.size]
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
