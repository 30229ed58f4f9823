"""The compiled-kernel cache (``kinematics/_kernel_cache.py``): damaged files are rebuilt with one
line, never a traceback; only folders no one else may write are trusted; the default folder is
the user's own, never the package's ``__pycache__``.

A tiny kernel of this file (compiled in well under a second) stands in for the kinematics
kernels; the CLI test with the real kernels is in ``tests/cli/test_reliability_input.py``.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numba
import numpy as np
import pytest

from iscr_fusion.kinematics import _kernel_cache as kc


def _twice(x):  # pragma: no cover - compiled
    s = 0.0
    for v in x:
        s += 2.0 * v
    return s


def _fresh(monkeypatch, root: Path):
    """A new dispatcher of ``_twice`` caching in ``root`` (as a new process would make it)."""
    monkeypatch.setattr(kc, "ROOT", root)
    monkeypatch.setattr(kc, "_SAID", set())
    return kc.cached(numba.njit(nogil=True)(_twice), _twice)


def _files(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*") if p.is_file() and "_twice" in p.name)


@pytest.mark.parametrize("damage", ["truncated_nbc", "random_nbi", "zero_length_both", "zero_length_nbi",
                                    "random_nbc", "unreadable_nbi"])
def test_a_damaged_cache_is_rebuilt_with_one_line(tmp_path, monkeypatch, capsys, damage):
    root = tmp_path / "cache"
    root.mkdir(mode=0o700)
    x = np.arange(5.0)
    assert _fresh(monkeypatch, root)(x) == 20.0  # compiled and saved
    files = _files(root)
    nbi = next(p for p in files if p.suffix == ".nbi")
    nbc = next(p for p in files if p.suffix == ".nbc")
    assert capsys.readouterr().err == ""
    rng = np.random.default_rng(1)
    if damage == "truncated_nbc":
        nbc.write_bytes(nbc.read_bytes()[:100])
    elif damage == "random_nbi":
        nbi.write_bytes(rng.bytes(300))
    elif damage == "random_nbc":
        nbc.write_bytes(rng.bytes(5000))
    elif damage == "zero_length_both":
        nbi.write_bytes(b"")
        nbc.write_bytes(b"")
    elif damage == "zero_length_nbi":
        nbi.write_bytes(b"")
    else:  # a file that cannot be opened (a folder in its place)
        nbi.unlink()
        nbi.mkdir()
    f = _fresh(monkeypatch, root)
    assert f(x) == 20.0 and f(x + 1) == 30.0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "compiled-kernel cache" in err and "damaged" in err and "rebuilding" in err, err
    if damage != "unreadable_nbi":  # rebuilt: the next process loads it, silently
        g = _fresh(monkeypatch, root)
        assert g(x) == 20.0
        assert capsys.readouterr().err == ""
        assert g.stats.cache_hits, "the rebuilt cache is loaded"


def test_an_unwritable_cache_costs_a_compile_not_the_run(tmp_path, monkeypatch, capsys):
    root = tmp_path / "cache"
    root.mkdir(mode=0o700)
    f = _fresh(monkeypatch, root)
    sub = Path(f._cache.cache_path)
    os.chmod(sub, 0o500)
    try:
        if os.access(sub, os.W_OK):  # root writes anywhere: make the save fail another way
            monkeypatch.setattr(kc.FunctionCache, "save_overload", lambda *a: (_ for _ in ()).throw(OSError(28, "No space left on device")))
        assert f(np.ones(3)) == 6.0
    finally:
        os.chmod(sub, 0o700)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot write the compiled-kernel cache" in err, err


@pytest.mark.parametrize("mode", [0o777, 0o770, 0o722])
def test_a_folder_others_may_write_is_not_trusted(tmp_path, monkeypatch, capsys, mode):
    root = tmp_path / "shared"
    root.mkdir()
    os.chmod(root, mode)
    assert "may be written by others" in (kc.unsafe_folder(root) or "")
    os.chmod(root, 0o700)
    assert kc.unsafe_folder(root) is None
    # a subfolder of the kernels others may write is not trusted either
    f = _fresh(monkeypatch, root)
    sub = Path(f._cache.cache_path)
    os.chmod(sub, mode)
    g = _fresh(monkeypatch, root)
    assert isinstance(g._cache, numba.core.caching.NullCache)
    assert g(np.ones(2)) == 4.0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "compiled-kernel cache not used" in err and "written by others" in err, err


def test_a_folder_above_others_may_write_is_not_trusted(tmp_path):
    top = tmp_path / "open"
    top.mkdir()
    os.chmod(top, 0o777)
    (top / "mine").mkdir(mode=0o700)
    assert "may be written by others" in kc.unsafe_folder(top / "mine")
    os.chmod(top, 0o1777)  # sticky, as /tmp: others cannot replace what is mine
    assert kc.unsafe_folder(top / "mine") is None


def _root_in(env: dict[str, str], cwd: Path) -> tuple[str, str]:
    code = "from iscr_fusion.kinematics import _kernel_cache as k; print(k.ROOT); print(k.WHY)"
    r = subprocess.run([sys.executable, "-c", code], env=env, cwd=cwd, capture_output=True, text=True, check=True)
    root, why = (r.stdout.splitlines() + ["", ""])[:2]
    return root, why


def test_the_cache_folder_is_the_users_own(tmp_path):
    base = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "XDG_CACHE_HOME")}
    home = tmp_path / "home"
    home.mkdir()
    root, _ = _root_in(dict(base, HOME=str(home)), tmp_path)
    assert root == str(home / ".cache" / "iscr-fusion" / "numba")
    assert (os.stat(root).st_mode & 0o777) == 0o700
    root, _ = _root_in(dict(base, HOME=str(home), XDG_CACHE_HOME=str(tmp_path / "xdg")), tmp_path)
    assert root == str(tmp_path / "xdg" / "iscr-fusion" / "numba")
    shared = tmp_path / "shared"
    shared.mkdir()
    os.chmod(shared, 0o777)
    root, why = _root_in(dict(base, NUMBA_CACHE_DIR=str(shared)), tmp_path)
    assert root == "None" and "may be written by others" in why
    import iscr_fusion
    assert Path(iscr_fusion.__file__).parent not in Path(kc.ROOT or "/").parents
