"""SIGINT and SIGTERM become a stop request while StopOnSignal is active."""

import os
import signal

import pytest

from sim_tasks.app.interrupts import StopOnSignal

pytestmark = pytest.mark.timeout(30)


@pytest.mark.parametrize(("sig", "status"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_sets_stop_instead_of_raising(sig, status):
    before = signal.getsignal(sig)
    with StopOnSignal(announce=False) as interrupt:
        assert not interrupt.stop.is_set()
        os.kill(os.getpid(), sig)
        assert interrupt.stop.wait(5)
        os.kill(os.getpid(), signal.SIGINT)  # a second signal changes nothing
    assert interrupt.signal_name == signal.Signals(sig).name
    assert interrupt.exit_status == status
    assert signal.getsignal(sig) is before


def test_the_first_signal_is_announced_once(capsys):
    with StopOnSignal() as interrupt:
        os.kill(os.getpid(), signal.SIGINT)
        os.kill(os.getpid(), signal.SIGINT)
        assert interrupt.stop.wait(5)
    assert capsys.readouterr().err.count("stopping after the step in flight") == 1


def test_ignore_after_keeps_a_late_signal_from_killing_an_exiting_command():
    before = signal.getsignal(signal.SIGTERM)
    try:
        with StopOnSignal(announce=False, ignore_after=True) as interrupt:
            os.kill(os.getpid(), signal.SIGTERM)
            assert interrupt.stop.wait(5)
        assert signal.getsignal(signal.SIGTERM) == signal.SIG_IGN
        os.kill(os.getpid(), signal.SIGTERM)  # ignored: the test goes on
    finally:
        signal.signal(signal.SIGTERM, before)
    with StopOnSignal(announce=False, ignore_after=True):
        pass  # no signal: the handlers are restored as usual
    assert signal.getsignal(signal.SIGTERM) is before
