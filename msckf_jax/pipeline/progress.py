"""Progress for the long commands (``run``, ``tune``, ``track``): a `tqdm` bar on a terminal,
and on anything else (a log file, CI) one plain line every few seconds at most."""

import sys
import time

from tqdm import tqdm


class LogProgress:
    """Progress for a stream that is not a terminal: one plain line every ``every_s`` seconds
    at most, and one at the end; the `tqdm` calls the commands make."""

    def __init__(self, total: int, stream, every_s: float = 5.0, unit: str = "frame"):
        self.total, self.stream, self.every_s, self.unit = total, stream, every_s, unit
        self.n, self.postfix = 0, {}
        self.started = self.printed = time.perf_counter()

    def update(self, n: int = 1) -> None:
        self.n += n
        if time.perf_counter() - self.printed >= self.every_s:
            self._line()

    def set_postfix(self, **values) -> None:
        self.postfix = values

    def _line(self) -> None:
        self.printed = time.perf_counter()
        extra = "".join(f", {k} {v}" for k, v in self.postfix.items())
        print(f"msckf-jax: {self.unit} {self.n}/{self.total}, "
              f"{self.printed - self.started:.0f} s{extra}", file=self.stream, flush=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self._line()


def progress_bar(total: int, enabled: bool = True, stream=None, unit: str = "frame"):
    """A `tqdm` bar of ``total`` ``unit`` s on a terminal, `LogProgress` lines elsewhere,
    nothing when not ``enabled``; ``stream`` defaults to stderr."""
    stream = stream or sys.stderr
    if enabled and not stream.isatty():
        return LogProgress(total, stream, unit=unit)
    return tqdm(total=total, unit=unit, disable=not enabled, file=stream)
