"""Seeds and generators of a run: one root seed, one stream per consumer, restorable states.

Every random number of a run descends from its root ``SeedSequence(seed)``
(design.md, Randomness):

* the streams of :data:`STREAMS` are its children by index (D-94), so
  changing how one consumer draws never shifts another's numbers; a new
  consumer is appended, never inserted;
* the seeds of an evaluation (an execution phase) are children of the
  ``eval`` stream at one key (D-93), the run's ``eval_seed`` (D-173):
  :func:`execution_seeds`;
* a checkpoint stores each live generator's bit-generator state as JSON and
  :func:`generator_from_state` rebuilds it, accepting only the bit
  generators numpy ships (:data:`BIT_GENERATORS`): a name read from a file
  never selects what is called (D-191).

Children are built by key (:func:`child_seed`) rather than by ``spawn``, so
each is a pure function of its key.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

# D-94: the root seed's SeedSequence children, by index.  New consumers are
# appended, never inserted, so existing streams keep their numbers.
STREAMS = ("env", "explore", "latent", "replay", "init", "eval", "update")
# The streams that are live generators during training (init is used once,
# eval is a pure function of the run seed and eval_seed, D-93).
GENERATOR_STREAMS = ("env", "explore", "latent", "replay", "update")
# Environment reset seeds are drawn in [0, ENV_SEED_HIGH): every gymnasium /
# PettingZoo seeding routine accepts a non-negative 31-bit integer.
ENV_SEED_HIGH = 2**31 - 1
# Children of a phase's SeedSequence (D-93): episode seeds, the shared latent
# seed, the per-agent policy-noise seeds, the per-agent independent latents.
_ENV, _SHARED_LATENT, _AGENT_NOISE, _AGENT_LATENT = 0, 1, 2, 3
# D-191: the bit generators a checkpoint may name (numpy's own).
BIT_GENERATORS = {
    "PCG64": np.random.PCG64,
    "PCG64DXSM": np.random.PCG64DXSM,
    "MT19937": np.random.MT19937,
    "Philox": np.random.Philox,
    "SFC64": np.random.SFC64,
}


def child_seed(ss: np.random.SeedSequence, *key: int) -> np.random.SeedSequence:
    """The descendant of ``ss`` at ``key`` (as ``spawn`` would make it), without spawning.

    ``SeedSequence.spawn`` child ``k`` is ``SeedSequence(entropy, spawn_key + (k,))``;
    building it directly keeps every stream a pure function of its key.
    """
    return np.random.SeedSequence(ss.entropy, spawn_key=(*ss.spawn_key, *key))


def stream_seed(seed: int, name: str) -> np.random.SeedSequence:
    """The root seed's child for consumer ``name`` (one of ``STREAMS``), D-94."""
    if name not in STREAMS:
        raise ValueError(f"stream: expected one of {STREAMS}, got {name!r}")
    return child_seed(np.random.SeedSequence(int(seed)), STREAMS.index(name))


def stream_generators(seed: int) -> dict[str, np.random.Generator]:
    """A fresh Generator for each of ``GENERATOR_STREAMS`` (D-94)."""
    return {k: np.random.default_rng(stream_seed(seed, k)) for k in GENERATOR_STREAMS}


@dataclass(frozen=True)
class ExecutionSeeds:
    """The seeds of one execution phase: what is distributed once, at its start (D-93).

    Attributes
    ----------
    env : SeedSequence
        Reset seeds of the phase's episodes.
    shared_latent : SeedSequence
        The one seed of Sec. 4.2; every agent builds its own generator from it.
    agent_noise : tuple of SeedSequence
        Agent i's policy-noise seed, length N.
    agent_latent : tuple of SeedSequence
        Agent i's own latent seed for ``exec_z = "independent"``, length N.
    """

    env: np.random.SeedSequence
    shared_latent: np.random.SeedSequence
    agent_noise: tuple[np.random.SeedSequence, ...]
    agent_latent: tuple[np.random.SeedSequence, ...]


def execution_seeds(
    eval_stream: np.random.SeedSequence, phase: int, n_agents: int
) -> ExecutionSeeds:
    """The seeds of execution phase ``phase`` of ``eval_stream`` (D-93).

    Training evaluates every time as phase ``eval_seed`` (D-173).
    """
    if int(phase) < 0:
        raise ValueError(f"phase: expected >= 0, got {phase}")
    ss = child_seed(eval_stream, int(phase))
    return ExecutionSeeds(
        env=child_seed(ss, _ENV),
        shared_latent=child_seed(ss, _SHARED_LATENT),
        agent_noise=tuple(child_seed(ss, _AGENT_NOISE, i) for i in range(n_agents)),
        agent_latent=tuple(child_seed(ss, _AGENT_LATENT, i) for i in range(n_agents)),
    )


def evaluation_seeds(seed: int, eval_seed: int, n_agents: int) -> ExecutionSeeds:
    """The seeds every evaluation of a run with root ``seed`` uses (D-93, D-173)."""
    return execution_seeds(stream_seed(seed, "eval"), eval_seed, n_agents)


def generator_from_state(state: Mapping, what: str = "generator") -> np.random.Generator:
    """A Generator whose bit generator is restored to ``state`` (``bit_generator.state``).

    Only the bit generators of :data:`BIT_GENERATORS` are accepted (D-191);
    anything else, or a state the bit generator refuses, is a ValueError
    naming ``what``.
    """
    name = state.get("bit_generator") if isinstance(state, Mapping) else None
    if name not in BIT_GENERATORS:
        raise ValueError(
            f"{what}: expected a bit generator state of one of {sorted(BIT_GENERATORS)}, "
            f"got bit_generator={name!r}"
        )
    bits = BIT_GENERATORS[name]()
    try:
        bits.state = dict(state)
    except (TypeError, ValueError, KeyError, OverflowError) as e:
        raise ValueError(f"{what}: invalid {name} state ({e})") from None
    return np.random.Generator(bits)
