"""Interrupts as a normal way to stop: SIGINT and SIGTERM end a run at a step boundary.

While :class:`StopOnSignal` is active, the first SIGINT (Ctrl-C) or SIGTERM sets
:attr:`StopOnSignal.stop`, which the executor checks between steps; the step in flight
finishes and the run writes everything a finished run writes. Later signals change
nothing (the results are being written, atomically). Outside the main thread, where
Python cannot take signals, it does nothing.
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable
from types import FrameType
from typing import Any

#: The signals that stop a run, and the exit status each gives (128 + the number).
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopOnSignal:
    """A context manager that turns SIGINT and SIGTERM into a stop request.

    Args:
        announce: print one line to standard error when the first signal arrives.
        ignore_after: once a signal arrived, leave SIGINT and SIGTERM ignored after the
            block instead of restoring the previous handlers: for a command that is
            about to exit, so that a late signal cannot kill it between its last write
            and its exit status.

    Attributes:
        stop: set by the first signal; hand it to the executor.
        signal_name: ``"SIGINT"`` or ``"SIGTERM"`` once one arrived, else None.
        exit_status: 128 + the signal's number once one arrived (130, 143), else None.
    """

    def __init__(self, announce: bool = True, ignore_after: bool = False):
        self.stop = threading.Event()
        self.ignore_after = ignore_after
        self.signal_name: str | None = None
        self.exit_status: int | None = None
        self.announce = announce
        self._previous: dict[int, Callable[[int, FrameType | None], Any] | int | None] = {}

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.signal_name is None:
            self.signal_name = signal.Signals(signum).name
            self.exit_status = 128 + signum
            if self.announce:
                print(
                    f"\n{self.signal_name}: stopping after the step in flight...",
                    file=sys.stderr,
                    flush=True,
                )
        self.stop.set()

    def __enter__(self) -> StopOnSignal:
        if threading.current_thread() is threading.main_thread():
            for sig in STOP_SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc_info) -> None:
        for sig, handler in self._previous.items():
            signal.signal(
                sig, signal.SIG_IGN if self.ignore_after and self.signal_name else handler
            )
        self._previous.clear()
