"""A progress bar for long runs: drawn from the calling thread, only on a terminal."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """Draws ``label [#####     ] 120/400 steps, 3.1 ms/step`` on ``stream``.

    Nothing is drawn when ``stream`` is not a terminal, nor before ``delay_s`` have passed
    (short runs stay quiet). Redraws at most ``rate_hz`` times a second.
    """

    def __init__(
        self,
        total: int,
        label: str = "",
        stream: TextIO | None = None,
        delay_s: float = 2.0,
        rate_hz: float = 10.0,
        enabled: bool | None = None,
    ):
        self.total = total
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.delay_s = delay_s
        self.interval = 1.0 / rate_hz
        self.start = time.monotonic()
        self.last_draw = 0.0
        self.drawn = False
        self.done = 0

    def update(self, done: int) -> None:
        self.done = done
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self.start < self.delay_s or now - self.last_draw < self.interval:
            if done < self.total or not self.drawn:
                return
        self.last_draw = now
        self.drawn = True
        width = 30
        filled = int(width * done / max(self.total, 1))
        rate = (now - self.start) / max(done, 1) * 1e3
        self.stream.write(
            f"\r{self.label} [{'#' * filled}{' ' * (width - filled)}] "
            f"{done}/{self.total} steps, {rate:.1f} ms/step"
        )
        self.stream.flush()

    def close(self) -> None:
        if self.drawn:
            self.stream.write("\n")
            self.stream.flush()
