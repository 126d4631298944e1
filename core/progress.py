"""Progress lines for long work: 'label i/N  elapsed  ETA', to a stream (stderr by default)."""

from __future__ import annotations

import sys
import time


def _fmt(seconds: float) -> str:
    seconds = max(0.0, seconds)
    m, s = divmod(int(round(seconds)), 60)
    return f"{m:d}:{s:02d}"


class Progress:
    """Call step() after each unit of work; it prints one line per step (or every `every` steps)."""

    def __init__(self, total: int, label: str = "frame", stream=None, every: int = 1, done: int = 0):
        self.total, self.label, self.every = int(total), label, max(1, int(every))
        self.stream = stream if stream is not None else sys.stderr
        self.start = time.perf_counter()
        self.first = done  # work already done before this run (resume) does not count for the ETA
        self.done = done

    def step(self, note: str = "") -> str:
        self.done += 1
        elapsed = time.perf_counter() - self.start
        rate = elapsed / max(1, self.done - self.first)
        eta = rate * (self.total - self.done)
        line = (f"{self.label} {self.done}/{self.total}  elapsed {_fmt(elapsed)}  ETA {_fmt(eta)}"
                + (f"  {note}" if note else ""))
        if self.done % self.every == 0 or self.done == self.total:
            print(line, file=self.stream, flush=True)
        return line

    @property
    def elapsed(self) -> float:
        return time.perf_counter() - self.start
