"""The e-stop latch: pressed at once, released only by a reset that came after every press.

Each layer (service, engine, driver) keeps one; docs/safety.md says which code holds which
invariant. A latch counts its presses, so a reset names the last press it has seen: a press
that arrives while the reset is on its way (or queued behind it) is never cleared by it.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class EstopLatch:
    """Set by `press()`; cleared by `release(seen)` only when no press came after `seen`."""

    presses: int = 0
    """How many times the latch was pressed, ever; a press's number is its generation."""
    released: int = 0
    """The generation the last successful reset released."""

    @property
    def engaged(self) -> bool:
        return self.presses > self.released

    def press(self) -> int:
        """Engage (idempotent in effect); returns this press's generation."""
        self.presses += 1
        return self.presses

    def release(self, seen: int) -> bool:
        """Release when `seen` (the generation the reset was asked under) is the latest press.

        False, and still engaged, when a press came after the reset was asked for.
        """
        if self.presses > seen:
            return False
        self.released = self.presses
        return True
