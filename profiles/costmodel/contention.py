"""How much throughput the host cores lose once runnable threads outnumber them: the
efficiency of :func:`taskgraph.replay.sharing_rate`, fitted from a recording's own spans."""

from __future__ import annotations

import math
from bisect import bisect_left
from collections import defaultdict
from collections.abc import Sequence
from typing import Any

from taskgraph.replay import sharing_rate

from .costs import _median

#: The efficiencies :func:`fit_efficiency` tries, from ideal sharing (1) down.
EFFICIENCIES = tuple(round(1.0 - 0.025 * i, 3) for i in range(25))  # 1.0 ... 0.4
#: Fewest recorded instances of a task (or kernel) for its spread to count in the fit.
MIN_INSTANCES = 5


class _Sharing:
    """The processor-sharing rate of one step's recorded spans, integrated: ``work(s, e)``
    is the work (s) a span ``[s, e)`` (ns) did at the recorded sharing
    (``taskgraph.replay.sharing_rate`` with ``efficiency``)."""

    def __init__(
        self,
        demands: list[tuple[int, int, int]],
        host_cores: int | None,
        efficiency: float = 1.0,
    ):
        self.host_cores = host_cores
        if host_cores is None:
            return
        delta: dict[int, int] = defaultdict(int)
        for s, e, d in demands:
            if e > s and d > 0:
                delta[s] += d
                delta[e] -= d
        self.times = sorted(delta)
        self.cumulative = [0.0]
        level = 0
        for i, t in enumerate(self.times[:-1]):
            level += delta[t]
            rate = sharing_rate(level, host_cores, efficiency)
            self.cumulative.append(self.cumulative[-1] + rate * (self.times[i + 1] - t))

    def _at(self, t: int) -> float:
        times = self.times
        if not times or t <= times[0]:
            return float(t - (times[0] if times else 0))
        i = bisect_left(times, t)
        if i < len(times) and times[i] == t:
            return self.cumulative[i]
        if i >= len(times):
            return self.cumulative[-1] + (t - times[-1])
        # inside piece i-1: interpolate
        t0, t1 = times[i - 1], times[i]
        c0, c1 = self.cumulative[i - 1], self.cumulative[i]
        return c0 + (c1 - c0) * (t - t0) / (t1 - t0)

    def work(self, start: int, end: int, demand: int) -> float:
        if self.host_cores is None or demand <= 0:
            return (end - start) * 1e-9
        return max(0.0, self._at(end) - self._at(start)) * 1e-9


#: A span the efficiency fit scores: ``(group, start ns, end ns, host demand)``; the
#: group is a CPU task's name or a kernel command's ``task/label``.
ScoredSpan = tuple[str, int, int, int]


def fit_efficiency(
    steps: Sequence[tuple[list[tuple[int, int, int]], list[ScoredSpan]]],
    host_cores: int | None,
    candidates: Sequence[float] = EFFICIENCIES,
) -> tuple[float | None, dict[str, Any]]:
    """The efficiency (:func:`taskgraph.replay.sharing_rate`) under which a recording's
    spans agree best with themselves.

    ``steps`` holds, per recorded step, its host demands ``(start ns, end ns, threads)``
    (as :class:`_Sharing` takes them) and the spans to score. Each candidate converts every
    scored span to the work it did alone; the same task (or kernel) does the same work
    every step, so the candidate whose work figures spread least (the mean absolute
    deviation of their logarithms from their group's median, over groups of at least
    :data:`MIN_INSTANCES` spans) is the fit. Returns ``(efficiency, facts)``, efficiency
    None when no scored span ran while more host threads were busy than ``host_cores``
    (nothing to fit); ``facts`` has the spans scored, the oversubscribed ones and each
    candidate's spread.
    """
    oversubscribed = 0
    scored = 0
    if host_cores is not None:
        for demands, spans in steps:
            # the efficiency matters to a span only where threads outnumbered the cores
            ideal = _Sharing(demands, host_cores, 1.0)
            halved = _Sharing(demands, host_cores, 0.5)
            for _, a, b, d in spans:
                if b > a and d > 0:
                    scored += 1
                    if halved.work(a, b, d) < ideal.work(a, b, d) * (1 - 1e-6):
                        oversubscribed += 1
    facts: dict[str, Any] = {"spans": scored, "oversubscribed_spans": oversubscribed}
    if host_cores is None or oversubscribed == 0:
        return None, facts
    spread: dict[float, float] = {}
    for eff in candidates:
        logs: dict[str, list[float]] = defaultdict(list)
        for demands, spans in steps:
            sharing = _Sharing(demands, host_cores, eff)
            for group, a, b, d in spans:
                w = sharing.work(a, b, d)
                if w > 0:
                    logs[group].append(math.log(w))
        deviations = [
            abs(v - m)
            for values in logs.values()
            if len(values) >= MIN_INSTANCES
            for m in (_median(values),)
            for v in values
        ]
        spread[eff] = sum(deviations) / len(deviations) if deviations else math.inf
    best = min(candidates, key=lambda e: (spread[e], -e))
    facts["spread"] = {f"{e:g}": round(v, 5) for e, v in spread.items()}
    return (None if not math.isfinite(spread[best]) else float(best)), facts
