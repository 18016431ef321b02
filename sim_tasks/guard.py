"""The per-step guard: a simulation that goes wrong stops, saying where and why.

A CPU task at the start of every step checks the state the previous step left (on a
worker, beside the device's grid build), in one cheap pass each: that every
position and velocity is finite, that no disc sits deeper than ``checks.max_overlap``
small radii in a wall or past it, and that no contact is deeper than that: the
small-small depth comes from each disc's nearest-neighbour distance, which the
collision kernel writes as it goes; the large-disc depths are returned by their
collision kernels. The first failure raises :class:`GuardError`.
"""

from __future__ import annotations


class GuardError(RuntimeError):
    """A step left the state unusable.

    Attributes:
        step: the step whose result failed (-1: the initial state).
        body: ``"small"`` or ``"large"``.
        slot: the disc's slot in the state arrays (small discs are re-sorted; the scene
            index is ``disc`` once known); -1 when unknown or not one disc.
        quantity: what failed (``position``, ``velocity``, ``wall depth``, ``overlap``).
        value: the offending value (depths in small radii).
        disc: the disc's index in the scene (None until mapped from the slot, unless
            given).
    """

    def __init__(
        self,
        step: int,
        body: str,
        slot: int,
        quantity: str,
        value: object,
        limit: float | None = None,
        disc: int | None = None,
    ):
        self.step, self.body, self.slot = step, body, slot
        self.quantity, self.value, self.limit = quantity, value, limit
        self.disc: int | None = disc
        super().__init__(self._message())

    def _message(self) -> str:
        when = "initial state" if self.step < 0 else f"after step {self.step}"
        if self.disc is not None:
            who = f"{self.body} disc {self.disc}"
        elif self.slot < 0:
            who = f"{self.body} discs"
        else:
            who = f"{self.body} disc in slot {self.slot}"
        if self.quantity in ("position", "velocity"):
            return f"{when}: {who}: {self.quantity} is not finite ({self.value})"
        return (
            f"{when}: {who}: {self.quantity} {self.value:.3g} small radii is over "
            f"the limit {self.limit:g} (checks.max_overlap)"
        )

    def name_disc(self, disc: int) -> None:
        """Replace the slot by the scene index of the disc in the message."""
        self.disc = disc
        self.args = (self._message(),)
