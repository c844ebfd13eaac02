"""Python's cyclic garbage collector, moved off the path from a BALL frame to its SERVO.

CPython collects when allocations pass a threshold, wherever that happens: in the middle of
a tick, between the frame's decode and the command's write, a young-generation pass costs
tens of microseconds and an older one milliseconds.  :class:`IdleCollector` turns the
automatic collection off and runs the same collections itself, by the same thresholds, at
a moment the runner chooses: right after a command went out, when the host has the rest of
the frame period to spare.  What start-up built (modules, config, the loop's objects) is
frozen out of the collector's sight (``gc.freeze``), so the oldest generation holds only
what the run allocated and stays cheap to scan.  Memory stays bounded exactly as with the
automatic collector: only the moment of each collection moves.
"""

from __future__ import annotations

import gc as _gc

__all__ = ["IdleCollector"]


class IdleCollector:
    """Collect garbage when told to, not when an allocation happens to cross a threshold.

    Parameters
    ----------
    gc : module-like
        ``collect``, ``freeze``, ``unfreeze``, ``enable``, ``disable``, ``isenabled``,
        ``get_count``, ``get_threshold`` (the :mod:`gc` module; a fake in tests).

    Attributes
    ----------
    collections : list of int
        How many collections :meth:`collect` ran per generation.
    """

    __slots__ = ("_gc", "_thresholds", "_was_enabled", "active", "collections")

    def __init__(self, gc=_gc):
        self._gc = gc
        self._thresholds = (0, 0, 0)
        self._was_enabled = False
        self.active = False
        self.collections = [0, 0, 0]

    def start(self) -> None:
        """After start-up: collect once, freeze what survived, stop automatic collection."""
        gc = self._gc
        if self.active:
            return
        self._thresholds = tuple(gc.get_threshold())
        self._was_enabled = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()
        self.active = True

    def collect(self) -> int | None:
        """The collection the automatic collector would have run by now (the oldest
        generation whose count passed its threshold), or nothing; returns the generation
        collected (None: none was due)."""
        if not self.active:
            return None
        counts, limits = self._gc.get_count(), self._thresholds
        # gen 0 counts allocations minus deallocations; gen 1 and 2 count collections of
        # the generation below since their own last one (CPython's collect_generations)
        if limits[0] <= 0 or counts[0] <= limits[0]:
            return None
        gen = 2 if counts[2] > limits[2] else 1 if counts[1] > limits[1] else 0
        self._gc.collect(gen)
        self.collections[gen] += 1
        return gen

    def stop(self) -> None:
        """Back to automatic collection, start-up's objects visible again."""
        if not self.active:
            return
        gc = self._gc
        gc.unfreeze()
        if self._was_enabled:
            gc.enable()
        self.active = False
