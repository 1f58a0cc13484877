"""Progress of long stages on stderr: a tqdm bar on a terminal, plain lines otherwise.

A log file or a pipe gets one line every ``interval`` seconds (and one at the
end) instead of hundreds of carriage returns.  Disabled, it prints nothing.

Public API
----------
progress_bar
    ``with progress_bar(total, "locate", "frame") as bar: bar.update(n)``.
"""

from __future__ import annotations

import sys
import time

__all__ = ["progress_bar"]

#: shortest stage (s) whose rate the plain progress lines print
MIN_RATE_SECONDS = 0.1


class _Lines:
    """Periodic plain progress lines for a stream that is not a terminal."""

    def __init__(self, total, desc, unit, interval, stream):
        self.total, self.desc, self.unit = total, desc, unit
        self.interval, self.stream = interval, stream
        self.n = 0
        self.t0 = self.last = time.monotonic()

    def _line(self):
        dt = max(time.monotonic() - self.t0, 1e-9)
        pct = f" ({100 * self.n / self.total:.0f}%)" if self.total else ""
        # a rate over less than a tenth of a second measures nothing (a resumed track read
        # its located chunks back and printed "3382757.4 frames/s")
        rate = f", {self.n / dt:.1f} {self.unit}s/s" if dt >= MIN_RATE_SECONDS else ""
        print(f"{self.desc}: {self.n}/{self.total} {self.unit}s{pct}, {dt:.1f} s{rate}",
              file=self.stream, flush=True)

    def update(self, n=1):
        self.n += n
        now = time.monotonic()
        if now - self.last >= self.interval:
            self.last = now
            self._line()

    def close(self):
        if self.n:
            self._line()
        self.n = 0


class _Null:
    def update(self, n=1):
        pass

    def close(self):
        pass


class _Bar:
    def __init__(self, impl):
        self.impl = impl

    def update(self, n=1):
        self.impl.update(n)

    def close(self):
        self.impl.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def progress_bar(total: int, desc: str, unit: str, *, enabled: bool = True,
                 interval: float = 10.0, stream=None) -> _Bar:
    """A progress reporter for ``total`` items of ``unit`` (singular).

    On a terminal (``stream.isatty()``) a tqdm bar; otherwise a plain line
    every ``interval`` seconds and at the end; nothing when not ``enabled``.
    """
    stream = sys.stderr if stream is None else stream
    if not enabled:
        return _Bar(_Null())
    isatty = getattr(stream, "isatty", None)
    if isatty is not None and isatty():
        from tqdm.auto import tqdm

        return _Bar(tqdm(total=total, desc=desc, unit=unit, file=stream))
    return _Bar(_Lines(total, desc, unit, interval, stream))
