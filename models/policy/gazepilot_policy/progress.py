"""Progress on long work: a tqdm bar on a terminal; otherwise (a log) a line every tenth of the
work or every half minute, whichever comes first."""

from __future__ import annotations

import sys
import time

from tqdm import tqdm


class Progress:
    def __init__(self, what: str, total: int) -> None:
        self.what, self.total, self._next = what, max(total, 1), 0.1
        self._bar = tqdm(total=total, desc=what) if sys.stderr.isatty() else None
        self._done = 0
        self._printed = time.monotonic()

    def update(self, done: int, **figures: float) -> None:
        if self._bar is not None:
            self._bar.update(done - self._done)
            if figures:
                self._bar.set_postfix({k: f"{v:.4g}" for k, v in figures.items()})
        elif (
            done / self.total >= self._next
            or done == self.total
            or time.monotonic() - self._printed > 30
        ):
            self._printed = time.monotonic()
            shown = " ".join(f"{k} {v:.4g}" for k, v in figures.items())
            print(f"{self.what}: {done}/{self.total} {shown}".rstrip(), flush=True)
            while done / self.total >= self._next:
                self._next += 0.1
        self._done = done

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
