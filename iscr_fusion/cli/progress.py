"""Progress bars (tqdm) that stay silent with ``--quiet`` or when stderr is not a terminal."""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any


class Progress:
    """A tqdm bar on stderr, or nothing when ``quiet``.

    Use as a context manager; :meth:`update_to` takes ``(done, total)``.
    """

    def __init__(self, desc: str, total: int | None = None, quiet: bool = False, unit: str = "it") -> None:
        self.bar: Any = None
        if not quiet:
            from tqdm import tqdm
            self.bar = tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, leave=False,
                            disable=not sys.stderr.isatty())

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        if self.bar is not None:
            self.bar.close()

    def update(self, n: int = 1) -> None:
        """Advance by ``n``."""
        if self.bar is not None:
            self.bar.update(n)

    def update_to(self, done: int, total: int) -> None:
        """Set the bar to ``done`` of ``total``."""
        if self.bar is not None:
            self.bar.total = total
            self.bar.n = done
            self.bar.refresh()

    def write(self, line: str) -> None:
        """Print ``line`` on stderr above the bar (alone when the bar is off), unless ``quiet``."""
        if self.bar is None:
            return
        if self.bar.disable:
            sys.stderr.write(line + "\n")
            sys.stderr.flush()
        else:
            self.bar.write(line, file=sys.stderr)

    @property
    def callback(self) -> Callable[[int, int], None]:
        """``update_to`` as a plain callable."""
        return self.update_to
