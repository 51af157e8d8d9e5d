"""The observer interface (see :mod:`jaxdem.observers`): every hook defaults to nothing."""

from __future__ import annotations

__all__ = ["Observer"]


class Observer:
    """Base of the observers: no accumulators, no carry, every hook a no-op."""

    name = "observer"
    #: True where ``on_event`` only adds per-event terms to its own accumulators (no
    #: carry, no other reads of ``acc``): :mod:`jaxdem.rounds` then calls it on a
    #: round's K events at once, as K lanes, and sums the lanes.  Every other observer
    #: is called there once per committed event, in the sequential order.
    lanes: bool = False
    float_fields: tuple = ()
    int_fields: tuple = ()
    targets: tuple = ()

    def init(self, ctx, state):
        return None

    def initial_fields(self, ctx, state) -> dict:
        """Start values of its accumulators other than zero ({name: (*B) array})."""
        return {}

    def on_event(self, ctx, ev, acc, carry):
        return acc, carry

    def on_rebase(self, ctx, carry, shift):
        return carry

    def at_sample(self, ctx, carry, F, ok):
        return carry

    def finish(self, ctx, carry, acc, F):
        return {}, {}

    def measure(self, run, per_replica, per_chunk, curves):
        pass

    def summary(self, result) -> dict:
        return {}
