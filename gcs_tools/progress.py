"""Progress for long runs: a tqdm bar on a terminal (when tqdm, from the ``report`` extra, is
installed), or plain ``LABEL: progress N / TOTAL UNIT`` lines when asked (a parent process
reads them: ``sitl demo`` draws its own bar from them), or nothing.
"""

from __future__ import annotations

import sys

PROGRESS_LINE = r"(\S+): progress (\d+(?:\.\d+)?) / (\d+(?:\.\d+)?) (\S+)"


class Progress:
    """Count ``done`` of ``total`` (in ``unit``); ``lines`` prints a line per whole unit."""

    def __init__(self, label: str, total: float, unit: str, lines: bool = False) -> None:
        self.label, self.total, self.unit, self.lines = label, total, unit, lines
        self.done = 0.0
        self._bar = None
        self._printed = -1
        if not lines and sys.stderr.isatty():
            try:
                from tqdm import tqdm
            except ImportError:
                tqdm = None
            if tqdm is not None:
                self._bar = tqdm(total=total, unit=unit, desc=label, leave=False,
                                 bar_format="{desc}: {bar} {n:.0f}/{total:.0f} {unit}")

    def update_to(self, done: float) -> None:
        done = min(max(done, 0.0), self.total)
        if self._bar is not None and done > self._bar.n:
            self._bar.update(done - self._bar.n)
        elif self.lines and int(done) > self._printed:
            self._printed = int(done)
            print(f"{self.label}: progress {int(done)} / {self.total:g} {self.unit}", flush=True)
        self.done = done

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
