"""The session-finish check of ``tests/conftest.py`` sees a process a test left behind, even one whose
parent has exited (the pytest process is its subreaper), and stops it."""
from __future__ import annotations

import subprocess
import sys

import children
import pytest


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_CHILD_SUBREAPER is Linux's")
def test_an_orphaned_grandchild_is_found_and_killed():
    assert children.become_subreaper()
    before = set(children.live_children())
    # a launcher that starts a long-running child and exits at once, as `rerun` killed without its group
    subprocess.run(["sh", "-c", "sleep 300 >/dev/null 2>&1 &"], check=True)
    left = [(p, cmd) for p, cmd in children.leftovers(grace_s=0.5) if p not in before]
    assert [cmd for _, cmd in left] == ["sleep 300"]
    children.kill_all([p for p, _ in left])
    assert not set(children.live_children()) - before
