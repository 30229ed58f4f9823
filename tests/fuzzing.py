"""Shared by the fuzz tests (hypothesis): bounds on memory and time, and the traceback tally.

Every fuzzed run must end in a result or in an :class:`~iscr_fusion.errors.IscrFusionError` (the
CLI's one exit-2 line); anything else would be a traceback and is counted by :class:`Tally`,
whose count each test prints and requires to be zero.  :func:`bounded` caps the address space
of this process (``RLIMIT_AS``, 2 GB above what it already uses) and each example's wall time
(``SIGALRM``), so an allocation or a hang past the bound fails the example.  :func:`drive` runs
one fuzzer under both bounds and prints its tally, also when it fails.

``FAST`` examples run in ``make test`` (well under a minute for all fuzz tests together);
``python benchmarks/fuzz_study.py`` runs every fuzzer with ten times more (``SLOW``), not
derandomised, and sums the tallies of :data:`TALLIES`.
"""
from __future__ import annotations

import resource
import signal
import traceback
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

from hypothesis import HealthCheck, settings

from iscr_fusion.errors import IscrFusionError

MEMORY_HEADROOM = 2 << 30
"""Bytes of address space a fuzzed run may add to this process."""
EXAMPLE_TIME_LIMIT_S = 20
"""Wall time of one fuzzed example [s]."""
FAST = settings(max_examples=40, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.function_scoped_fixture])
SLOW = settings(FAST, max_examples=400, derandomize=False)
"""Ten times more examples, random (``benchmarks/fuzz_study.py``)."""


class Hang(Exception):
    """An example ran past :data:`EXAMPLE_TIME_LIMIT_S`."""


def _vm_size() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    return 0


@contextmanager
def bounded() -> Iterator[None]:
    """Cap this process's address space at its current size plus :data:`MEMORY_HEADROOM`."""
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    limit = _vm_size() + MEMORY_HEADROOM
    if hard != resource.RLIM_INFINITY:
        limit = min(limit, hard)
    resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


@contextmanager
def time_limit(seconds: int = EXAMPLE_TIME_LIMIT_S) -> Iterator[None]:
    """Raise :class:`Hang` when the block runs longer than ``seconds`` (main thread only)."""
    def alarm(signum: int, frame: Any) -> None:
        raise Hang(f"ran past {seconds} s")
    previous = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


TALLIES: list[Tally] = []
"""Every tally made in this process, in order (read by ``benchmarks/fuzz_study.py``)."""


@dataclass
class Tally:
    """Examples run, clean errors, and would-be tracebacks (with the first few)."""

    name: str
    examples: int = 0
    errors: int = 0
    tracebacks: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        TALLIES.append(self)

    def run(self, fn: Callable[[], Any]) -> Any:
        """Run one example: an ``IscrFusionError`` is the clean exit-2 outcome; anything else is a
        traceback (recorded and re-raised, so that hypothesis shrinks it)."""
        self.examples += 1
        try:
            with time_limit():
                return fn()
        except IscrFusionError:
            self.errors += 1
            return None
        except BaseException:
            self.tracebacks.append(traceback.format_exc(limit=-12))
            raise

    def report(self) -> str:
        return (f"{self.name}: {self.examples} fuzzed runs, {self.errors} clean one-line errors, "
                f"{len(self.tracebacks)} tracebacks")


def drive(tally: Tally, check: Callable[[], None]) -> Tally:
    """Run the hypothesis test ``check`` within :func:`bounded`, print the tally (also when an
    example failed and hypothesis re-raises it) and require zero tracebacks."""
    try:
        with bounded():
            check()
    finally:
        print("\n" + tally.report(), flush=True)
    assert tally.tracebacks == [], tally.tracebacks[0]
    return tally


def fuzz_each(cfg: Any, name: str, strategy: Any, exercise: Callable[[Any], Any]) -> Tally:
    """The plain fuzzer: every example drawn from ``strategy`` runs ``exercise(example)`` through a
    new :class:`Tally` ``name``, under hypothesis settings ``cfg``, driven by :func:`drive`."""
    from hypothesis import given
    tally = Tally(name)

    @cfg
    @given(strategy)
    def check(example: Any) -> None:
        tally.run(lambda: exercise(example))

    return drive(tally, check)



MAX_MESSAGE = 1000
"""Longest error line a fuzzed YAML may give [characters] (messages are bounded, never a whole value)."""


def yaml_mutations(text: str) -> Any:
    """A hypothesis strategy of YAML documents made from ``text`` (a shipped file) by the edits
    that broke the old loaders: a key given twice (with another value), a tab at the start of a
    line, an anchor whose value nests aliases to it ``depth`` times with ``width`` each (a few
    hundred bytes that expand to ``width ** depth`` nodes), a merge key, a long scalar, an
    undefined alias, a CRLF file; one to three of them per document."""
    from hypothesis import strategies as st
    lines = text.splitlines(keepends=True)
    keyed = [i for i, ln in enumerate(lines) if ":" in ln and not ln.lstrip().startswith("#")]

    @st.composite
    def mutated(draw: Any) -> str:
        out = list(lines)
        for _ in range(draw(st.integers(1, 3))):
            kind = draw(st.sampled_from(["duplicate", "tab", "aliases", "merge", "long", "undefined", "crlf"]))
            i = draw(st.sampled_from(keyed))
            line = out[i] if i < len(out) else out[-1]
            indent = line[: len(line) - len(line.lstrip(" -"))].replace("-", " ")
            key = line.lstrip(" -").split(":", 1)[0]
            if kind == "duplicate":
                value = draw(st.sampled_from(["25.0", "x", "[1, 2]", "{}", "null", "-1"]))
                out.insert(i + 1, f"{indent}{key}: {value}\n")
            elif kind == "tab":
                out[i] = "\t" + line.lstrip(" ")
            elif kind == "aliases":
                depth, width = draw(st.integers(1, 10)), draw(st.integers(2, 9))
                head = ["z0: &z0 [1.0, 2.0]\n"] + [f"z{k}: &z{k} [{', '.join([f'*z{k - 1}'] * width)}]\n"
                                                   for k in range(1, depth + 1)]
                out[i] = f"{indent}{key}: *z{depth}\n"
                out = head + out
            elif kind == "merge":
                out = ["base: &base {name: merged, length: 0.2}\n"] + out
                out.insert(i + 2, f"{indent}<<: *base\n")
            elif kind == "long":
                out[i] = f"{indent}{key}: {'y' * draw(st.sampled_from([300, 100_000]))}\n"
            elif kind == "undefined":
                out[i] = f"{indent}{key}: *{'n' * draw(st.sampled_from([3, 50_000]))}\n"
            else:
                out = [ln.replace("\n", "\r\n") for ln in out]
        return "".join(out)

    return mutated()


def bounded_message(fn: Callable[[], Any]) -> Callable[[], Any]:
    """``fn`` whose clean error must be at most :data:`MAX_MESSAGE` characters (a longer one is
    counted as a traceback by :class:`Tally`)."""
    def run() -> Any:
        try:
            return fn()
        except IscrFusionError as exc:
            if len(str(exc)) > MAX_MESSAGE:
                raise AssertionError(f"an error line of {len(str(exc))} characters: {str(exc)[:200]}...") from None
            raise
    return run
