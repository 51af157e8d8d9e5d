"""A dependency-free progress bar on stderr, updated from the host between chunks.

Contract: ``Progress(enabled=None)`` draws only when enabled, or -- when
``enabled`` is None -- when stderr is a terminal and the run has lasted more
than ``delay`` seconds, so short runs and piped output stay silent.  Nothing
here is called from inside jitted code.
"""

from __future__ import annotations

import sys
import time

__all__ = ["Progress"]


class Progress:
    def __init__(self, enabled: bool | None = None, delay: float = 2.0, stream=None):
        self.stream = stream if stream is not None else sys.stderr
        if enabled is None:
            enabled = bool(getattr(self.stream, "isatty", lambda: False)())
            self.delay = delay
        else:
            self.delay = 0.0 if enabled else float("inf")
        self.enabled = enabled
        self.start = time.perf_counter()
        self.drawn = False

    def update(self, label: str, done: int, total: int) -> None:
        elapsed = time.perf_counter() - self.start
        if not self.enabled or elapsed < self.delay:
            return
        frac = done / total if total else 1.0
        width = 30
        filled = int(round(frac * width))
        eta = elapsed / frac - elapsed if frac > 0 else float("nan")
        self.stream.write(
            f"\r{label:>11s} [{'#' * filled}{'.' * (width - filled)}] {100 * frac:5.1f}% "
            f"{elapsed:6.1f}s elapsed, ~{eta:5.1f}s left")
        self.stream.flush()
        self.drawn = True

    def close(self) -> None:
        if self.drawn:
            self.stream.write("\n")
            self.stream.flush()
            self.drawn = False
