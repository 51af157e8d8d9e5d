"""Status codes and the one rule that combines them (engine replicas and fits).

Contract
--------
* :class:`Status` is the single enumeration of outcomes, per replica in the
  engine (an int32 array element) and per data set in :mod:`jaxdem.fit`.
  Anything but ``OK`` excludes a replica from every average.
* :func:`merge_status` is the only way a code is set: the first non-OK code
  wins, so a replica flagged ``OVERLAP`` stays ``OVERLAP`` whatever happens
  next.  It is elementwise (scalars, (R,) arrays), usable inside jitted loops.
* :data:`NAMES` gives the JSON names (``"ok"``, ``"event_budget"``, ...): a
  contract, later versions add names and never rename them.

Codes 0-5 and 8-10 are the engine's (0-5 keep their numbers from the first
release); 6-7 are fit outcomes.  ``EVENT_BUDGET`` is the engine's "budget exhausted",
``MAX_STEPS`` the fit's.
"""

from __future__ import annotations

import enum

import jax.numpy as jnp

__all__ = ["Status", "NAMES", "DESCRIPTIONS", "merge_status", "status_name"]


class Status(enum.IntEnum):
    """Per-replica (engine) or per-data-set (fit) outcome."""

    OK = 0
    OVERLAP = 1        # a pair closer than 1 - tolerance (engine)
    NON_FINITE = 2     # NaN/inf in an event time, a velocity, a chi^2 or a parameter
    NO_EVENT = 3       # nothing will ever happen (e.g. all disks at relative rest)
    EVENT_BUDGET = 4   # too many non-collision events for the collisions asked for
    PADDING = 5        # not a replica: filler so the replica count divides a tile/device count
    MAX_STEPS = 6      # fit: iteration budget used up before convergence
    STALLED = 7        # fit: linesearch found no decrease
    INELASTIC_COLLAPSE = 8  # engine: collisions pile up in a vanishing time (e < 1)
    CELL_OVERFLOW = 9  # engine: a cell of the grid had no free slot (the host re-bins)
    NO_PROGRESS = 10   # engine: rounds of parallel events stopped committing events (a bug)


#: JSON names of the codes (``summary()["status"]`` keys).
NAMES = {Status.OK: "ok", Status.OVERLAP: "overlap", Status.NON_FINITE: "non_finite",
         Status.NO_EVENT: "no_event", Status.EVENT_BUDGET: "event_budget",
         Status.PADDING: "padding", Status.MAX_STEPS: "max_steps", Status.STALLED: "stalled",
         Status.INELASTIC_COLLAPSE: "inelastic_collapse", Status.CELL_OVERFLOW: "cell_overflow",
         Status.NO_PROGRESS: "no_progress"}

# Kept on the class too (``Status.NAMES[code]``), as the first release had it.
Status.NAMES = NAMES

#: One-line descriptions (the fit's ``status`` string).
DESCRIPTIONS = {
    Status.OK: "converged",
    Status.OVERLAP: "overlap beyond the tolerance",
    Status.NON_FINITE: "non-finite chi^2 or parameters",
    Status.NO_EVENT: "no event will ever happen",
    Status.EVENT_BUDGET: "event budget used up",
    Status.PADDING: "padding",
    Status.MAX_STEPS: "max_steps reached",
    Status.STALLED: "stalled: linesearch found no decrease",
    Status.INELASTIC_COLLAPSE: "inelastic collapse",
    Status.CELL_OVERFLOW: "a cell of the neighbour grid overflowed",
    Status.NO_PROGRESS: "rounds of parallel events committed no event (a bug: please report it)",
}


def merge_status(status, condition, code):
    """``code`` where ``status`` is still OK and ``condition`` holds, else ``status``
    (the first non-OK code wins).  Elementwise; keeps ``status``'s dtype."""
    status = jnp.asarray(status)
    return jnp.where((status == Status.OK) & condition, jnp.asarray(code, status.dtype), status)


def status_name(code) -> str:
    """JSON name of an integer code (``code_<n>`` for an unknown one)."""
    try:
        return NAMES[Status(int(code))]
    except ValueError:
        return f"code_{int(code)}"
