"""Progress for long stages: a tqdm bar on a terminal, plain lines otherwise (DVC and CI logs).

``progress(iterable, desc)`` behaves like ``tqdm``; off a terminal it prints one line per item (or every
``every`` items, always the last), with the elapsed time and the last ``set_postfix`` values, to stderr.
``done(stage, t0)`` prints the stage's wall time."""
from __future__ import annotations

import sys
import time
from typing import Iterable, Iterator, TypeVar

from tqdm import tqdm

T = TypeVar("T")


class progress:
    def __init__(self, iterable: Iterable[T], desc: str, total: int | None = None, every: int = 1,
                 enabled: bool | None = None, stream=None):
        self.iterable, self.desc, self.every = iterable, desc, max(int(every), 1)
        self.total = total if total is not None else (len(iterable) if hasattr(iterable, "__len__") else None)
        self.stream = stream or sys.stderr
        self.enabled = True if enabled is None else bool(enabled)
        tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.bar = tqdm(iterable, desc=desc, total=self.total, file=self.stream) if self.enabled and tty else None
        self.postfix: dict[str, str] = {}

    def set_postfix(self, **kw) -> None:
        self.postfix = {k: str(v) for k, v in kw.items()}
        if self.bar is not None:
            self.bar.set_postfix(**kw)

    def __iter__(self) -> Iterator[T]:
        if self.bar is not None:
            yield from self.bar
            return
        t0 = time.perf_counter()
        i = 0
        for i, item in enumerate(self.iterable, 1):
            yield item
            if self.enabled and (i % self.every == 0 or i == self.total):
                self._line(i, time.perf_counter() - t0)

    def _line(self, i: int, elapsed: float) -> None:
        of = f"/{self.total}" if self.total else ""
        extra = " ".join(f"{k}={v}" for k, v in self.postfix.items())
        print(f"{self.desc}: {i}{of} [{elapsed:.1f} s] {extra}".rstrip(), file=self.stream, flush=True)


def done(stage: str, t0: float, stream=None) -> float:
    """Print ``<stage>: wall time X s`` and return it."""
    wall = time.perf_counter() - t0
    print(f"{stage}: wall time {wall:.1f} s", file=stream or sys.stderr, flush=True)
    return wall
