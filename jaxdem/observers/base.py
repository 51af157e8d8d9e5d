"""The observer interface (see :mod:`jaxdem.observers`): every hook defaults to nothing."""

from __future__ import annotations

__all__ = ["Observer"]


class Observer:
    """Base of the observers: no accumulators, no carry, every hook a no-op."""

    name = "observer"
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
