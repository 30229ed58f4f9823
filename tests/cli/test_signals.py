"""SIGTERM and Ctrl-C (any number of times) at any instant of a run leave either the complete set
of outputs or nothing, never a staging folder or a ``.partial``, and never a traceback.

The instant is the input here (the property holds at every one): signals are sent at fractions
of the duration of a reference run of the same command, up to its very end, when the outputs
are moved into place.  More instants run with the slow tests.
"""
from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path

import pytest

from iscr_fusion.cli.outputs import Terminated
from iscr_fusion.io.bags import read_estimates
from reliability import EXE, TIME_LIMIT_S, fresh_copy, leftovers, limits, tracebacks, tree_digest

ARGS = ("track", "rec", "--robot", "r.yaml", "--out", "e", "--rrd", "e.rrd", "--quiet")
FAST = (0.5, 0.9, 1.0)
SLOW = (0.2, 0.8, 0.95, 0.98)


@pytest.fixture(scope="module")
def work(workspace, tmp_path_factory):
    root = fresh_copy(workspace, tmp_path_factory.mktemp("signals") / "ws")
    t0 = time.perf_counter()
    r = subprocess.run([EXE, *ARGS], cwd=root, capture_output=True, text=True, timeout=TIME_LIMIT_S)
    assert r.returncode == 0, r.stderr
    duration = time.perf_counter() - t0
    subprocess.run(["rm", "-rf", str(root / "e"), str(root / "e.rrd")], check=True)
    return root, duration


def interrupt(root: Path, at_s: float, signals: tuple[int, ...]) -> tuple[int, str]:
    p = subprocess.Popen([EXE, *ARGS], cwd=root, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=limits())
    try:
        p.wait(timeout=at_s)
    except subprocess.TimeoutExpired:
        for s in signals:
            p.send_signal(s)
    _, err = p.communicate(timeout=TIME_LIMIT_S)
    return p.returncode, err


def check(root: Path, before: dict, status: int, err: str, expected: int | tuple[int, ...]) -> str:
    assert tracebacks(err) == 0, err
    assert leftovers(root) == [], (status, err)
    done = (root / "e").exists() or (root / "e.rrd").exists()
    allowed = expected if isinstance(expected, tuple) else (expected,)
    killed = tuple(128 - s for s in allowed)  # the default action: before Python installs its handlers, or at exit
    if done:  # the complete set: both, readable
        assert (root / "e.rrd").stat().st_size > 10_000 and len(read_estimates(root / "e").t_ns) == 101
        assert status in (0, *allowed, *killed), err
        subprocess.run(["rm", "-rf", str(root / "e"), str(root / "e.rrd")], check=True)
    elif status in killed:  # killed while the interpreter started (nothing had begun) or ended
        assert err.count("\n") <= 1, err
    else:  # nothing, and the one line says so
        assert status in allowed and "nothing written" in err and err.count("\n") == 1, (status, err)
    assert tree_digest(root) == before
    return "complete" if done else "nothing"


@pytest.mark.parametrize("name,signals,status", [("SIGTERM", (signal.SIGTERM,), 143),
                                                 ("Ctrl-C x3", (signal.SIGINT,) * 3, 130)])
def test_a_signal_at_any_instant_leaves_all_or_nothing(work, name, signals, status):
    root, duration = work
    before = tree_digest(root)
    seen = [check(root, before, *interrupt(root, f * duration, signals), status) for f in FAST]
    print(f"\n{name} at {FAST} of {duration:.1f} s: {seen}")


@pytest.mark.slow
@pytest.mark.parametrize("name,signals,status", [("Ctrl-C then SIGTERM", (signal.SIGINT, signal.SIGTERM), (130, 143))])
def test_a_signal_at_more_instants_leaves_all_or_nothing(work, name, signals, status):
    root, duration = work
    before = tree_digest(root)
    seen = [check(root, before, *interrupt(root, f * duration, signals), status) for f in SLOW]
    print(f"\n{name} at {SLOW} of {duration:.1f} s: {seen}")


@pytest.mark.parametrize("inner, status", [(KeyboardInterrupt, 130), (Terminated, 143)])
def test_a_signal_inside_a_c_callback_is_still_one_line(monkeypatch, capsys, inner, status):
    """Ctrl-C while numba unpickles a cached kernel reaches Python as a SystemError whose cause is the
    KeyboardInterrupt: still the interrupted line and status, no traceback; other SystemErrors propagate."""
    import argparse

    import iscr_fusion.cli as cli_module

    def wrapped(_args):
        try:
            raise inner()
        except KeyboardInterrupt as exc:
            raise SystemError("returned a result with an exception set") from exc

    class Parser:
        def parse_args(self, _argv):
            return argparse.Namespace(command="track", func=wrapped)

    monkeypatch.setattr(cli_module, "build_parser", Parser)
    assert cli_module.main([]) == status
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and ("terminated" if inner is Terminated else "interrupted") in err

    def other(_args):
        raise SystemError("a real one")

    class Other(Parser):
        def parse_args(self, _argv):
            return argparse.Namespace(command="track", func=other)

    monkeypatch.setattr(cli_module, "build_parser", Other)
    with pytest.raises(SystemError):
        cli_module.main([])
