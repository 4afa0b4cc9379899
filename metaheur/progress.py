"""Progress of long work: tqdm's bar on a terminal, a few plain lines on stderr otherwise (a log
file gets no carriage returns), nothing when off. One helper for the optimisers' epochs and for
any count of items (refits, vehicles)."""

from __future__ import annotations

import sys
from typing import Any


class PlainProgress:
    """Progress as plain lines on stderr: one at the start, one every ``every`` units (default
    a tenth of ``total``, or 25 without a total) and one at the end, each with the postfix."""

    def __init__(
        self, total: int | None, desc: str, unit: str, initial: int = 0, every: int | None = None
    ) -> None:
        self.total, self.n, self.desc, self.unit = total, initial, desc, unit
        self.step = every or (max(1, total // 10) if total else 25)
        self.postfix = ""
        self._write("start")

    def _write(self, what: str) -> None:
        of = f"/{self.total}" if self.total else ""
        extra = f", {self.postfix}" if self.postfix else ""
        print(f"{self.desc}: {what}, {self.unit} {self.n}{of}{extra}", file=sys.stderr, flush=True)

    def update(self, n: int = 1) -> None:
        """Count ``n`` more units; write a line when a step is complete."""
        self.n += n
        if self.n % self.step == 0 and self.n != self.total:
            self._write("running")

    def set_postfix(self, **values: Any) -> None:
        """What the next line reports besides the count."""
        self.postfix = ", ".join(f"{key}={value}" for key, value in values.items())

    def set_postfix_str(self, text: str) -> None:
        """What the next line reports besides the count, as it is."""
        self.postfix = text

    def close(self) -> None:
        """The last line: finished (all ``total`` units) or stopped (budget, callback, error)."""
        self._write("finished" if self.total and self.n >= self.total else "stopped")


class SilentProgress:
    """Progress that shows nothing (the same methods)."""

    def update(self, n: int = 1) -> None:
        """Nothing."""

    def set_postfix(self, **values: Any) -> None:
        """Nothing."""

    def set_postfix_str(self, text: str) -> None:
        """Nothing."""

    def close(self) -> None:
        """Nothing."""


def progress_bar(
    total: int | None,
    desc: str,
    unit: str = "epoch",
    *,
    initial: int = 0,
    every: int | None = None,
    enabled: bool = True,
) -> Any:
    """A progress display for ``total`` units: tqdm's bar on a terminal, :class:`PlainProgress`
    lines otherwise (``every`` units a line), :class:`SilentProgress` when not ``enabled``. All
    three take ``update``, ``set_postfix``, ``set_postfix_str`` and ``close``."""
    if not enabled:
        return SilentProgress()
    if not sys.stderr.isatty():
        return PlainProgress(total, desc, unit, initial, every)
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit=unit, mininterval=0.5)
