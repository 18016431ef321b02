"""The replay's simulated clock: discrete events with processor sharing of host cores, and
an optional slowdown curve for CPU tasks."""

from __future__ import annotations

import heapq
import math
from collections import deque
from collections.abc import Mapping
from typing import Any

#: Requests a process yields (see :class:`SimClock`).
BLOCK = ("block",)
GIL = ("gil",)


def delay(seconds: float) -> tuple:
    """Pass ``seconds`` of time, using no host core."""
    return ("delay", max(0.0, seconds), 0, "")


def sharing_rate(demand: int, host_cores: int | None) -> float:
    """The speed (0 to 1) of each busy host thread while ``demand`` host threads of work
    share ``host_cores`` cores (ideal processor sharing): 1 while they fit, else
    ``host_cores / demand``. ``host_cores`` None: every thread has a core. The one
    definition the fit (``profiles.costmodel.fit``) and the replay's clock share."""
    if host_cores is None or demand <= host_cores:
        return 1.0
    return host_cores / demand


def slowdown_key(kernel: bool, others: int) -> str:
    """The key of a CPU task's slowdown (:attr:`SimClock.cpu_slowdown`, the fit's
    ``profiles.costmodel.cpu_slowdown``): ``throughout/<others>`` beside a device kernel
    taking host cores, else ``none/<others>``; ``others`` the other busy CPU tasks,
    capped at :data:`SLOWDOWN_OTHERS`."""
    return f"{'throughout' if kernel else 'none'}/{min(others, SLOWDOWN_OTHERS)}"


#: The most other busy CPU tasks a slowdown curve tells apart (more count as this many).
SLOWDOWN_OTHERS = 2


def work(seconds: float, demand: int, role: str = "") -> tuple:
    """``seconds`` of work at full speed on ``demand`` host threads. ``role`` ``cpu`` (a
    CPU task) or ``kernel`` (a device kernel taking host cores) marks the work the
    slowdown curve (:attr:`SimClock.cpu_slowdown`) slows or looks at."""
    return ("work", max(0.0, seconds), demand, role)


class SimClock:
    """A discrete-event clock with processor sharing.

    Processes are generators that yield ``delay(s)`` (pass time), ``work(s, demand)``
    (``s`` seconds of work at full speed on ``demand`` host threads), ``BLOCK`` (wait
    until some process calls :meth:`wake`) or ``GIL`` (take the interpreter lock,
    waiting in line while another process holds it; :meth:`release_gil` gives it to the
    longest waiter). While ``D`` host threads of work are active, each progresses at
    ``min(1, host_cores / D)`` (:func:`sharing_rate`); work with demand 0 at full speed.
    With ``gil`` False the lock is always free.

    ``cpu_slowdown`` (``{slowdown_key(kernel, others): s}``, s ≥ 1 slower): a CPU task's
    work (role ``cpu``) progresses instead at ``1 / s`` for what runs beside it (a
    ``kernel`` job, the other ``cpu`` jobs); where the curve has no key, by sharing.
    """

    EPS = 1e-13  # s: work left below this is done

    def __init__(
        self,
        host_cores: int | None,
        gil: bool = False,
        cpu_slowdown: Mapping[str, float] | None = None,
    ):
        self.now = 0.0
        self.host_cores = host_cores
        self.gil = gil
        self.gil_holder: Any = None
        self._gil_waiters: deque[Any] = deque()
        self._timers: list[tuple[float, int, Any]] = []
        self._jobs: list[list[Any]] = []  # [remaining s, demand, process, seq, role]
        self._seq = 0
        self.cpu_slowdown = dict(cpu_slowdown or {})

    def release_gil(self, proc: Any) -> None:
        """``proc`` lets go of the interpreter lock (a blocking call, a nogil kernel)."""
        if not self.gil or self.gil_holder is not proc:
            return
        self.gil_holder = None
        if self._gil_waiters:
            self.gil_holder = self._gil_waiters.popleft()
            self._push(self.now, self.gil_holder)

    def _push(self, t: float, proc: Any) -> None:
        self._seq += 1
        heapq.heappush(self._timers, (t, self._seq, proc))

    def start(self, proc: Any) -> None:
        self._push(self.now, proc)

    def wake(self, proc: Any, delay: float = 0.0) -> None:
        self._push(self.now + max(0.0, delay), proc)

    def _resume(self, proc: Any) -> None:
        try:
            request = next(proc)
        except StopIteration:
            return
        if request is BLOCK:
            return
        if request is GIL:
            if not self.gil or self.gil_holder is None or self.gil_holder is proc:
                self.gil_holder = proc if self.gil else None
                self._push(self.now, proc)
            else:
                self._gil_waiters.append(proc)
            return
        what, seconds, demand, role = request
        if what == "work" and demand > 0 and self.host_cores is not None and seconds > 0:
            self._seq += 1
            self._jobs.append([seconds, demand, proc, self._seq, role])
        else:
            self._push(self.now + seconds, proc)

    def _rates(self) -> list[float]:
        """Each active job's speed (0 to 1), in ``_jobs`` order."""
        share = sharing_rate(sum(j[1] for j in self._jobs), self.host_cores)
        curve = self.cpu_slowdown
        if not curve:
            return [share] * len(self._jobs)
        kernel = any(j[4] == "kernel" for j in self._jobs)
        busy = sum(j[4] == "cpu" for j in self._jobs)
        rates = []
        for j in self._jobs:
            s = curve.get(slowdown_key(kernel, busy - 1)) if j[4] == "cpu" else None
            rates.append(share if s is None else 1.0 / s)
        return rates

    def run(self) -> None:
        while self._timers or self._jobs:
            rates = self._rates()
            t_job = min(
                (j[0] / r for j, r in zip(self._jobs, rates, strict=True)), default=math.inf
            )
            t_job += self.now
            t_timer = self._timers[0][0] if self._timers else math.inf
            t_next = min(t_job, t_timer)
            if self._jobs:
                dt = t_next - self.now
                for j, r in zip(self._jobs, rates, strict=True):
                    j[0] -= dt * r
                done = [j for j in self._jobs if j[0] <= self.EPS]
                if done:
                    self._jobs = [j for j in self._jobs if j[0] > self.EPS]
                    for j in sorted(done, key=lambda j: j[3]):
                        self._push(t_next, j[2])
            self.now = t_next
            while self._timers and self._timers[0][0] <= self.now:
                _, _, proc = heapq.heappop(self._timers)
                self._resume(proc)
