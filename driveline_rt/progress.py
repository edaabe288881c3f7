"""Progress bars for long CLI runs: drawn on stderr when it is a terminal, silent otherwise.

Silent when stderr is a pipe or a file, when ``CI`` is set (CI runners often fake a TTY), and
when ``DRIVELINE_RT_PROGRESS=0``; ``DRIVELINE_RT_PROGRESS=1`` forces a bar (for tests). Only
stderr is drawn on, so piped stdout stays clean. Redraws are rate limited, so a caller may call
``update`` on every item.

    with Progress("replay", total=len(frames), unit="frames") as bar:
        for i, f in enumerate(frames):
            ...
            bar.update(i + 1)

    with activity("simulating the truth model"):   # no count known: spinner and elapsed time
        trace = scenario.simulate()
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TextIO

_MIN_REDRAW_S = 0.1
_WIDTH = 30
_SPINNER = "|/-\\"


def progress_enabled(stream: TextIO | None = None) -> bool:
    """Whether a progress bar should be drawn on ``stream`` (default stderr)."""
    forced = os.environ.get("DRIVELINE_RT_PROGRESS", "").strip()
    if forced in ("0", "1"):
        return forced == "1"
    if os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no"):
        return False
    stream = stream if stream is not None else sys.stderr
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # closed or not a real stream
        return False


class Progress:
    """One bar (``total`` known) or a counter (``total=None``) on one line of ``stream``."""

    def __init__(self, label: str, total: float | None = None, *, unit: str = "",
                 stream: TextIO | None = None, enabled: bool | None = None) -> None:
        self.label = label
        self.total = total
        self.unit = unit
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = progress_enabled(self.stream) if enabled is None else enabled
        self.done = 0.0
        self._t0 = time.monotonic()
        self._last_draw = -1.0
        self._drawn = False

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def update(self, done: float) -> None:
        """Set the amount done (in ``unit``); redraws at most every 0.1 s."""
        self.done = done
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._last_draw >= _MIN_REDRAW_S:
            self._last_draw = now
            self._draw(now)

    def line(self, now: float | None = None) -> str:
        """The text of the bar as it would be drawn now."""
        elapsed = (time.monotonic() if now is None else now) - self._t0
        unit = f" {self.unit}" if self.unit else ""
        if self.total:
            frac = min(max(self.done / self.total, 0.0), 1.0)
            full = round(frac * _WIDTH)
            bar = "#" * full + "-" * (_WIDTH - full)
            return (f"{self.label} [{bar}] {100 * frac:5.1f} % "
                    f"{_fmt(self.done)}/{_fmt(self.total)}{unit}  {elapsed:.1f} s")
        spin = _SPINNER[int(elapsed / _MIN_REDRAW_S) % len(_SPINNER)]
        done = f" {_fmt(self.done)}{unit}" if self.done else ""
        return f"{self.label} {spin}{done}  {elapsed:.1f} s"

    def _draw(self, now: float) -> None:
        try:
            self.stream.write("\r\x1b[2K" + self.line(now))
            self.stream.flush()
            self._drawn = True
        except (OSError, ValueError):
            self.enabled = False  # the terminal went away: never fail the run for a bar

    def close(self) -> None:
        """Erase the bar so the command's own output starts on a clean line."""
        if self.enabled and self._drawn:
            try:
                self.stream.write("\r\x1b[2K")
                self.stream.flush()
            except (OSError, ValueError):
                pass
        self.enabled = False


@contextmanager
def activity(label: str, *, stream: TextIO | None = None,
             enabled: bool | None = None) -> Iterator[Progress]:
    """A spinner with the elapsed time for work that reports no progress of its own.

    A daemon thread redraws it; the work runs in the caller's thread.
    """
    bar = Progress(label, None, stream=stream, enabled=enabled)
    if not bar.enabled:
        yield bar
        return
    stop = threading.Event()

    def spin() -> None:
        while not stop.wait(_MIN_REDRAW_S):
            bar.update(bar.done)

    thread = threading.Thread(target=spin, name="progress", daemon=True)
    thread.start()
    try:
        yield bar
    finally:
        stop.set()
        thread.join()
        bar.close()


def _fmt(x: float) -> str:
    return f"{x:.0f}" if abs(x) >= 100 or float(x).is_integer() else f"{x:.1f}"
