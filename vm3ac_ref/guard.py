"""The non-finite guard: a NaN or inf stops training naming what, when and which agent (D-192).

Training stops with a ``FloatingPointError`` whose message names the
quantity, the training step and the agent (or the entry of an array
without agents), whichever check found it: the loop's own checks of
rewards, observations, the centralized input and actions
(:func:`raise_if_nonfinite`), or an input check of the environment adapter
or of the networks (:class:`~vm3ac_ref._checks.NonFiniteError`, translated
by :func:`guard_error`).  The loop then adds which checkpoint is kept.
Arrays with agents have them on their first axis (``(N, ...)``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from vm3ac_ref._checks import NonFiniteError

# What an input check's argument name means in a message (substring -> quantity, per agent).
_QUANTITIES = (
    ("observations", "observation", True),
    ("state", "centralized input x", False),
    ("actions", "action", True),
)


def _who(index: tuple[int, ...], agents: Sequence[str], per_agent: bool) -> str:
    """``agent 'name'`` for a per-agent index, else ``entry``."""
    if per_agent and index and 0 <= index[0] < len(agents):
        return f"agent {agents[index[0]]!r}"
    return "entry"


def _at(where: int | str) -> str:
    """``at step 8`` for a step number, ``where`` itself for a phrase."""
    return f"at step {where}" if isinstance(where, int | np.integer) else str(where)


def raise_if_nonfinite(values, quantity: str, where: int | str, agents: Sequence[str]) -> None:
    """Raise ``FloatingPointError`` naming the quantity, ``where`` and the agent of a NaN/inf.

    ``values`` has the agents on its first axis (``(N, ...)``); any other
    leading size (e.g. ``x (X,)``) is reported by its index instead.
    ``where`` is a training step, or a phrase such as ``"in the evaluation
    at training step 40"``.
    """
    v = np.asarray(values, dtype=np.float64)
    bad = ~np.isfinite(v)
    if not np.any(bad):
        return
    idx = tuple(int(k) for k in np.argwhere(bad)[0])
    per_agent = v.ndim >= 1 and v.shape[0] == len(agents)
    who = _who(idx, agents, per_agent)
    raise FloatingPointError(f"non-finite {quantity} {_at(where)}, {who} (index {idx}): {v[idx]}")


def guard_error(
    err: NonFiniteError, where: int | str, agents: Sequence[str], source: str | None = None
) -> FloatingPointError:
    """The guard's ``FloatingPointError`` for an input check's :class:`NonFiniteError`.

    The environment adapter's names (``... observations``, ``... state``,
    ``actions``) become the quantities the loop's own checks name;
    anything else is ``source`` (e.g. ``"policy output"``) with the
    checked argument's name, per agent (network tensors are ``(N, ...)``).
    """
    default = (None, f"{source or 'value'} ({err.name})", True)
    _, quantity, per_agent = next((q for q in _QUANTITIES if q[0] in err.name), default)
    who = _who(err.index, agents, per_agent)
    return FloatingPointError(
        f"non-finite {quantity} {_at(where)}, {who} (index {err.index}): {err.value}"
    )
