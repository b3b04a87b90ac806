"""Ctrl-C during training, taken at a step boundary where a checkpoint is exact (D-184).

While :class:`DeferredInterrupt` is active the first SIGINT only sets a
flag; the training loop polls it between steps, writes a checkpoint at the
current step and raises :class:`Interrupted` (built by :func:`interrupted`,
with the command that resumes the run), which ``vm3ac`` turns into exit
status 130.  A second SIGINT interrupts at once.
"""

from __future__ import annotations

import os
import signal
import threading
from pathlib import Path

from vm3ac_ref.rundir import CHECKPOINT, resume_command


class Interrupted(KeyboardInterrupt):
    """Training stopped by Ctrl-C (SIGINT) at a step boundary, after a checkpoint.

    A KeyboardInterrupt, so code that handles Ctrl-C handles it too (and
    ``except Exception`` does not swallow it); :attr:`step` is the step of
    the checkpoint written.
    """

    def __init__(self, message: str, step: int):
        super().__init__(message)
        self.step = step


def interrupted(step: int, directory: str | os.PathLike, env_name: str | None) -> Interrupted:
    """The :class:`Interrupted` raised once the checkpoint at ``step`` is written."""
    d = Path(directory)
    return Interrupted(
        f"interrupted (Ctrl-C) at step {step}; checkpoint written to {d / CHECKPOINT}; "
        f"continue with `{resume_command(d, env_name)}`",
        step,
    )


class DeferredInterrupt:
    """While active, the first SIGINT only sets :attr:`requested`; a second one interrupts.

    The training loop polls :attr:`requested` between steps, so a Ctrl-C is
    taken where the run's state is consistent and a checkpoint is exact.
    Outside the main thread (where signal handlers cannot be set) it does
    nothing and SIGINT behaves as usual.
    """

    def __init__(self):
        self.requested = False
        self._previous = None
        self._active = False

    def _handler(self, signum, frame) -> None:
        if self.requested:  # a second Ctrl-C: stop now, without a new checkpoint
            raise KeyboardInterrupt
        self.requested = True

    def __enter__(self) -> DeferredInterrupt:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handler)
            self._active = True
        return self

    def __exit__(self, *exc) -> None:
        if self._active:
            signal.signal(signal.SIGINT, self._previous)
            self._active = False
