"""vm3ac_ref.interrupt: Ctrl-C deferred to a step boundary."""

import os
import signal

import pytest

from vm3ac_ref import interrupt


def test_the_first_ctrl_c_is_deferred_and_a_second_interrupts():
    before = signal.getsignal(signal.SIGINT)
    with interrupt.DeferredInterrupt() as stop:
        os.kill(os.getpid(), signal.SIGINT)
        assert stop.requested
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
    assert signal.getsignal(signal.SIGINT) is before
