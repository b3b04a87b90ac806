"""What an observer of the training loop sees (D-194).

:func:`vm3ac_ref.train.run_loop` (and ``train``, ``resume``, ``advance``)
take a :class:`TrainObserver` and call it with the objects the loop used,
as it used them: after each environment step (:class:`EnvStepEvent`), each
gradient step (:class:`UpdateEvent`: replay indices, batch, noise, the
state before and after, ``info`` and the algorithm's step record from
``update_step_recorded``) and each episode end (:class:`EpisodeEndEvent`).
Nothing is recomputed or copied for it: a golden trace in train mode
records what the update actually used, with no copy of the loop.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class EnvStepEvent:
    """What environment step ``t`` (0-based: ``run.step`` before it) drew and stored.

    Attributes
    ----------
    t : int
        Environment steps taken before this one.
    reset_seed : int or None
        The reset seed drawn from the environment stream if this step started
        an episode, else None.
    episode_latent : int or None
        The episode latent k drawn at that start (``NO_LATENT`` for
        algorithms without one), else None.
    drawn : mapping
        The acting noise: ``{"uniform": (N, A)}`` during warm-up, else
        ``{"z": (1, Z), "eps": (N, 1, A)}`` (D-64).
    action : ndarray
        ``a_t (N, A)``, the action taken.
    slot : int
        The replay-buffer slot the transition was stored in.
    done : bool
        Whether the episode ended (terminated or truncated).
    """

    t: int
    reset_seed: int | None
    episode_latent: int | None
    drawn: Mapping[str, np.ndarray]
    action: np.ndarray
    slot: int
    done: bool


@dataclass(frozen=True)
class UpdateEvent:
    """One gradient step as the loop ran it: its inputs, the states around it, its outputs.

    ``step`` is the environment step after which it ran and ``update`` its
    index (``n_updates`` before it).  ``indices (B,)`` are the replay slots
    drawn (D-91); ``batch`` the minibatch (with its latents for MAVEN);
    ``noise`` the step's noise; ``before``/``after`` the TrainState around
    the step; ``info`` what ``update_step`` returns; ``record`` the
    algorithm's step record (the third value of its
    ``update_step_recorded``: the values the losses computed, in
    :mod:`vm3ac_ref.records`); ``grads`` the gradients the step applied
    (``{optimizer: FlatParams}``, its fourth value).
    """

    step: int
    update: int
    indices: np.ndarray
    batch: Any
    noise: Any
    before: Any
    after: Any
    info: Mapping[str, Any]
    record: Any
    grads: Any


@dataclass(frozen=True)
class EpisodeEndEvent:
    """A training episode ended after environment step ``step`` (D-96, D-144).

    ``episode`` is the finished :class:`~vm3ac_ref.run.Episode` (its x_0,
    latent and return); ``before`` is the state before the per-episode
    target update and ``on_episode_end``, ``targets`` the state after the
    target update (``before`` itself when there was none), ``after`` the
    state after ``on_episode_end``; ``info`` is that hook's info.
    """

    step: int
    episode: Any
    before: Any
    targets: Any
    after: Any
    info: Mapping[str, Any]


class TrainObserver:
    """Base of the loop's observers: every method is a no-op; override what you need.

    An observer must not change the run or draw from its generators; it
    sees the objects the loop used (no copies), so it copies what it keeps
    when later steps could change it in place.
    """

    def on_env_step(self, run, event: EnvStepEvent) -> None:
        """After an environment step is stored (before any update it triggers)."""

    def on_update(self, run, event: UpdateEvent) -> None:
        """After each gradient step."""

    def on_episode_end(self, run, event: EpisodeEndEvent) -> None:
        """After an episode's end-of-episode updates."""


NO_OBSERVER = TrainObserver()
