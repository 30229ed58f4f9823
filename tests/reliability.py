"""Shared by the reliability tests: the real CLI in a bounded subprocess, tree hashes, leftovers,
and the workspace of inputs (a 10 s recording in three storages, crafted faulty bags and
descriptions) every case starts from.

A run may use at most :data:`MEMORY_LIMIT` bytes of address space (``RLIMIT_AS`` in the child)
and :data:`TIME_LIMIT_S` seconds; a run past either fails its test.
"""
from __future__ import annotations

import copy
import hashlib
import os
import resource
import shutil
import signal
import stat
import subprocess
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from helpers import ROBOTS, SCENARIOS

EXE = str(Path(sys.executable).parent / "iscr-fusion")
MEMORY_LIMIT = 2 << 30
"""Address space of one CLI run [bytes]."""
TIME_LIMIT_S = 60.0
"""Wall time of one CLI run on the 10 s recording [s]."""
LEFTOVER_MARKS = (".iscr-staging-", ".iscr-aside-", ".partial")
"""Names that only a run that did not clean up leaves behind."""


def limits(fsize: int | None = None) -> Callable[[], None]:
    """A ``preexec_fn``: the memory limit, and a file-size limit (a full disk) when ``fsize``."""
    def apply() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))
        if fsize is not None:
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
            resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))
    return apply


def run_cli(args: Sequence[str], cwd: Path, fsize: int | None = None,
            timeout: float = TIME_LIMIT_S) -> subprocess.CompletedProcess[str]:
    """``iscr-fusion ARGS`` in ``cwd`` under the limits (``subprocess.TimeoutExpired`` past the time limit)."""
    env = dict(os.environ, PYTHONFAULTHANDLER="0")
    return subprocess.run([EXE, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout,
                          preexec_fn=limits(fsize), env=env, stdin=subprocess.DEVNULL)


def tree_digest(root: Path, skip: Sequence[str] = ()) -> dict[str, str]:
    """Every entry under ``root`` (not following symlinks) -> a hash of its bytes, or its kind.

    Entries whose relative path is, or lies under, one of ``skip`` are left out."""
    out: dict[str, str] = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in sorted(dirnames + filenames):
            p = Path(dirpath) / name
            rel = str(p.relative_to(root))
            if any(rel == s or rel.startswith(s.rstrip("/") + "/") for s in skip):
                continue
            st = os.lstat(p)
            if stat.S_ISLNK(st.st_mode):
                out[rel] = f"link:{os.readlink(p)}"
            elif stat.S_ISREG(st.st_mode):
                out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
            elif stat.S_ISDIR(st.st_mode):
                out[rel] = "dir"
            else:
                out[rel] = f"special:{stat.S_IFMT(st.st_mode)}"
        dirnames[:] = [d for d in dirnames if not (Path(dirpath) / d).is_symlink()]
    return out


def leftovers(root: Path) -> list[str]:
    """Staging folders, moved-aside outputs and ``.partial`` files under ``root``."""
    return [str(p.relative_to(root)) for p in root.rglob("*") if any(m in p.name for m in LEFTOVER_MARKS)]


def tracebacks(text: str) -> int:
    """How many Python tracebacks a stderr holds."""
    return text.count("Traceback (most recent call last)")


# ------------------------------------------------------------------ the workspace
ROBOT_YAML = yaml.safe_load((ROBOTS / "iscr.yaml").read_text())

BAD_DESCRIPTIONS: dict[str, Callable[[dict], None]] = {
    "length_1e308": lambda d: d["chain"][3].update(length=1e308),
    "turns_1e12": lambda d: d["chain"][3]["strings"][1].update(turns=1e12),
    "radius_1e300": lambda d: d["chain"][3]["strings"][0].update(radius=1e300),
    "sigma_1e300": lambda d: d["chain"][3]["strings"][0].update(sigma=1e300),
    "prior_1e300": lambda d: d["chain"][3].update(prior_sigma=[1e300, 1.0, 1.0]),
    "process_1e300": lambda d: d["chain"][4].update(process_sigma=[1.0, 1e300, 1.0]),
    "magnus_steps_1e9": lambda d: d["chain"][3].update(magnus_steps=10**9),
    "quadrature_order_1e8": lambda d: d["chain"][3].update(quadrature_order=10**8),
    "modes_200": lambda d: d["chain"][3].update(modes=[200, 200, 200]),
    "same_topics": lambda d: d.update(topics={"strings": "/iscr/sensors", "joints": "/iscr/sensors"}),
}
"""Descriptions the validator used to accept although they overflow or allocate without limit."""


@dataclass
class Workspace:
    """The template folder every case copies (see :func:`build_workspace`)."""

    root: Path
    names: dict[str, str] = field(default_factory=dict)


def _write_bag(path: Path, messages: list, robot, storage: str = "mcap", kind_types: dict | None = None,
               receive: Callable[[int, object], int] | None = None) -> None:
    """Sensor messages as a bag; ``kind_types`` replaces a topic's messages by another type."""
    from iscr_fusion.io.bags import BagWriter
    with BagWriter(path, storage) as w:
        for i, m in enumerate(messages):
            topic = robot.topics[m.kind]
            t_rx = receive(i, m) if receive else 1_700_000_000_000_000_000 + i * 5_000_000
            other = (kind_types or {}).get(m.kind)
            if other == "string":
                w.write(topic, w.T["std_msgs/msg/String"](data="not a JointState"), t_rx)
            elif other == "pose":
                w.write(topic, w.pose_stamped(max(m.t_ns, 1), "base", np.eye(4)), t_rx)
            else:
                w.write(topic, w.joint_state(m.t_ns, list(m.readings), np.array(list(m.readings.values()))), t_rx)


def build_workspace(root: Path) -> Workspace:
    """Inputs of every case: ``r.yaml``, ``sc.yaml``, ``rec`` (10 s at 10 Hz, mcap, with truth),
    ``rec_sq`` (sqlite3), ``rec.bag`` (ROS 1), ``proj/rec``, ``est_old`` (an earlier estimate
    bag), ``prior_only`` (an estimate bag of the prior alone), faulty bags (``bad_strings``,
    ``bad_joints``, ``big``, ``back``, ``equal``, ``unknown``, ``negstamp``), faulty
    descriptions (``binary.yaml``, ``deep.yaml`` and :data:`BAD_DESCRIPTIONS`), ``anydir/``,
    ``loop`` (a symlink loop), ``plots_old/`` (PNGs of an earlier evaluate), ``file.bag``."""
    from iscr_fusion.cli import main
    from iscr_fusion.estimation.propagate import to_estimates
    from iscr_fusion.estimation.replay import run_tracker
    from iscr_fusion.estimation.types import Measurement
    from iscr_fusion.io.bags import read_for_robot, write_estimates
    from iscr_fusion.kinematics.robot import Robot
    root.mkdir(parents=True, exist_ok=True)
    (root / "r.yaml").write_text((ROBOTS / "iscr.yaml").read_text())
    (root / "sc.yaml").write_text((SCENARIOS / "tip_load.yaml").read_text())
    for name, storage in (("rec", "mcap"), ("rec_sq", "sqlite3"), ("rec.bag", "ros1")):
        assert main(["simulate", "--robot", str(root / "r.yaml"), "--out", str(root / name), "--duration", "10",
                     "--rate", "10", "--storage", storage, "--quiet"]) == 0
    shutil.copytree(root / "rec", root / "proj" / "rec")
    assert main(["track", str(root / "rec"), "--robot", str(root / "r.yaml"), "--out", str(root / "est_old"),
                 "--quiet"]) == 0
    robot = Robot.from_yaml(root / "r.yaml")
    rec = read_for_robot(root / "rec", robot)
    ms = rec.measurements
    empty = [Measurement(m.t_ns, m.kind, {}) for m in ms]
    prior = run_tracker(robot, empty)
    write_estimates(root / "prior_only", to_estimates(robot, prior), robot.base_frame)
    _write_bag(root / "bad_strings", ms, robot, kind_types={"strings": "string"})
    _write_bag(root / "bad_joints", ms, robot, kind_types={"joints": "pose"})
    big = copy.deepcopy(ms)
    first = next(m for m in big[20:] if m.kind == "strings")
    first.readings[next(iter(first.readings))] = 1e300
    _write_bag(root / "big", big, robot)
    t0 = ms[0].t_ns
    back = [Measurement(t0 + (len(ms) - i) * 50_000_000, m.kind, m.readings) for i, m in enumerate(ms)]
    _write_bag(root / "back", back, robot)
    _write_bag(root / "equal", [Measurement(t0, m.kind, m.readings) for m in ms], robot)
    _write_bag(root / "unknown", [Measurement(m.t_ns, m.kind, {f"x{k}": v for k, v in m.readings.items()})
                                  for m in ms], robot)
    _write_bag(root / "negstamp", [Measurement(m.t_ns - t0 - 2_000_000_001 if i < 30 else m.t_ns, m.kind, m.readings)
                                   for i, m in enumerate(ms)], robot)
    rng = np.random.default_rng(0)
    (root / "binary.yaml").write_bytes(bytes(rng.integers(0, 256, 4096, dtype=np.uint8)))
    (root / "deep.yaml").write_text("[" * 5000 + "]" * 5000 + "\n")
    for name, edit in BAD_DESCRIPTIONS.items():
        d = copy.deepcopy(ROBOT_YAML)
        edit(d)
        (root / f"{name}.yaml").write_text(yaml.safe_dump(d))
    (root / "anydir").mkdir()
    (root / "anydir" / "notes.txt").write_text("a folder that no run may delete\n")
    os.symlink("loop", root / "loop")
    (root / "plots_old").mkdir()
    for n in ("est_old_tip_error.png", "est_old_backbone_error.png", "est_old_nees.png"):
        (root / "plots_old" / n).write_bytes(b"\x89PNG earlier plot")
    (root / "file.bag").write_bytes(b"an earlier regular file\n")
    return Workspace(root)


def fresh_copy(ws: Workspace, dest: Path) -> Path:
    """A copy of the workspace (symlinks kept as links)."""
    shutil.copytree(ws.root, dest, symlinks=True)
    return dest
