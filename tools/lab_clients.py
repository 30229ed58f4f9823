"""The outputs opened by a ROS lab's own tools, from Debian's packages (``make clients``; not part of ``make test``).

Needs ``check_urdf`` (``liburdfdom-tools``), ROS 1's ``rosbag`` for the system ``python3``
(``python3-rosbag``) and, for the RViz check, ``rviz``, ``roscore`` (``ros-core``), ``Xvfb`` (``xvfb``)
and ``import`` (``imagemagick``).  In a fresh folder it simulates a recording, writes the URDF and
ROS 1 estimate bags (``track`` and ``smooth --with-truth --out EST.bag``), then checks:

* ``check_urdf`` parses the URDF: one chain, every link;
* ``rosparam``'s YAML (the system PyYAML, as ``rosparam set /robot_description "$(cat robot.urdf)"``
  parses it) gives the URDF text back as one string;
* ROS 1's own ``rosbag`` reads every message of every estimate bag, each topic's ``header.seq``
  counting 1, 2, ... and the message counts equal what iscr-fusion wrote;
* RViz (ROS 1) under Xvfb, fed the robot_description parameter and ``rosbag play`` of an estimate bag
  with ``datasets/iscr_ros1.rviz``, screenshotted at two times: the robot's pixels are there and move
  between the two, and the ellipsoid markers' colour appears.

It prints one table of what passed; a check whose tool is missing is reported as NOT RUN (with the
package to install), and the exit status is 0 only when every check ran and passed.  Every process
it starts is stopped (by its process group) before it ends.

Usage: ``python tools/lab_clients.py [--keep DIR]`` (from the repository, with iscr-fusion installed).
"""
from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from contextlib import ExitStack
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EXE = str(Path(sys.executable).parent / "iscr-fusion")
SYSTEM_PYTHON = "/usr/bin/python3"
DISPLAY = ":99"
ELLIPSOID_RGB = (255, 204, 0)
"""The ellipsoid markers' colour (``iscr_fusion.kinematics.markers.COLORS``), drawn at alpha 0.3."""

ROSBAG_CHECK = r'''
import json, sys, rosbag
out = {}
for path in sys.argv[1:]:
    counts, seqs = {}, {}
    with rosbag.Bag(path) as bag:
        for topic, msg, _t in bag.read_messages():
            counts[topic] = counts.get(topic, 0) + 1
            h = getattr(msg, "header", None)
            if h is None and hasattr(msg, "transforms"):
                h = msg.transforms[0].header
            if h is None and hasattr(msg, "markers") and msg.markers:
                h = msg.markers[0].header
            if h is not None:
                seqs.setdefault(topic, []).append(h.seq)
    ok = {}
    for t, s in seqs.items():  # 1, 2, ... per topic (on /tf one header per transform: 1, 1 + k, ...)
        d = s[1] - s[0] if len(s) > 1 else 1
        ok[t] = d > 0 and s == list(range(1, 1 + d * len(s), d))
    out[path] = {"counts": counts, "seq_ok": ok}
print(json.dumps(out))
'''

YAML_CHECK = r'''
import sys, yaml
text = open(sys.argv[1]).read()
value = yaml.safe_load(text)
assert isinstance(value, str), type(value)
import xml.etree.ElementTree as ET
a, b = ET.fromstring(value), ET.fromstring(text)
assert [e.attrib for e in a.iter()] == [e.attrib for e in b.iter()]
print("ok")
'''


class Procs:
    """Processes started in their own process group, all stopped on :meth:`stop_all`."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen[bytes]] = []

    def start(self, *args: str, env: dict[str, str] | None = None, log: Path | None = None) -> subprocess.Popen[bytes]:
        if log is None:
            p = subprocess.Popen(list(args), stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, env=env,
                                 start_new_session=True)
        else:
            with open(log, "wb") as out:  # the child keeps its own descriptor
                p = subprocess.Popen(list(args), stdout=out, stderr=subprocess.STDOUT, env=env, start_new_session=True)
        self.procs.append(p)
        return p

    def stop_all(self) -> None:
        for p in reversed(self.procs):
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        deadline = time.monotonic() + 10
        for p in reversed(self.procs):
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(5)


def run(*args: str, cwd: Path, timeout: float = 900,
        env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(list(args), cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)


def missing(*tools: str) -> list[str]:
    return [t for t in tools if shutil.which(t) is None and not Path(t).exists()]


def written_counts(bag: Path) -> dict[str, int]:
    """Messages per topic as iscr-fusion (rosbags) reads the bag."""
    from rosbags.highlevel import AnyReader
    with AnyReader([bag]) as r:
        return {c.topic: c.msgcount for c in r.connections}


def check_urdf(work: Path) -> tuple[bool, str]:
    r = run("check_urdf", "robot.urdf", cwd=work)
    ok = r.returncode == 0 and "Successfully Parsed XML" in r.stdout
    lines = (r.stdout + r.stderr).strip().splitlines()
    chain = next((line.strip() for line in lines if line.startswith("robot name is")), "")
    return ok, (chain + ", parsed") if ok else (lines[-1] if lines else f"exit status {r.returncode}")


def check_yaml(work: Path) -> tuple[bool, str]:
    r = run(SYSTEM_PYTHON, "-c", YAML_CHECK, "robot.urdf", cwd=work)
    return r.returncode == 0, "one string, the same XML" if r.returncode == 0 else r.stderr.strip().splitlines()[-1]


def check_rosbag(work: Path, bags: list[Path]) -> tuple[bool, str]:
    import json
    r = run(SYSTEM_PYTHON, "-c", ROSBAG_CHECK, *map(str, bags), cwd=work)
    if r.returncode != 0:
        return False, r.stderr.strip().splitlines()[-1]
    got = json.loads(r.stdout)
    problems = []
    total = 0
    for bag in bags:
        g = got[str(bag)]
        want = written_counts(bag)
        total += sum(g["counts"].values())
        if g["counts"] != want:
            problems.append(f"{bag.name}: read {g['counts']} of {want}")
        bad = [t for t, ok in g["seq_ok"].items() if not ok]
        if bad:
            problems.append(f"{bag.name}: seq not 1, 2, ... on {', '.join(bad)}")
    return not problems, "; ".join(problems) or f"{total} messages of {len(bags)} bags, seq per topic"


def _pixels(png: Path) -> object:
    import numpy as np
    from matplotlib.image import imread
    img = imread(png)
    return (np.asarray(img)[..., :3] * (255 if img.dtype != np.uint8 else 1)).astype(int)


def check_rviz(work: Path, procs: Procs) -> tuple[bool, str]:
    import numpy as np
    env = {**os.environ, "DISPLAY": DISPLAY, "ROS_MASTER_URI": "http://127.0.0.1:11411", "ROS_HOME": str(work)}
    procs.start("Xvfb", DISPLAY, "-screen", "0", "1280x960x24", "-nolisten", "tcp", log=work / "xvfb.log")
    procs.start("roscore", "-p", "11411", env=env, log=work / "roscore.log")
    deadline = time.monotonic() + 60
    while run("rosparam", "list", cwd=work, env=env, timeout=30).returncode != 0:
        if time.monotonic() > deadline:
            return False, "roscore did not start"
        time.sleep(1)
    r = run("rosparam", "set", "--textfile=robot.urdf", "/robot_description", cwd=work, env=env)
    if r.returncode != 0:
        return False, f"rosparam: {r.stderr.strip()}"
    run("rosparam", "set", "/use_sim_time", "true", cwd=work, env=env)
    procs.start("rviz", "-d", str(ROOT / "datasets" / "iscr_ros1.rviz"), env=env, log=work / "rviz.log")
    time.sleep(15)  # RViz starts and loads the robot model
    procs.start("rosbag", "play", "--clock", "--loop", "--rate", "0.5", "est.bag", env=env, log=work / "play.log")
    shots = []
    for k, wait in enumerate((8.0, 4.0)):
        time.sleep(wait)
        png = work / f"rviz_{k}.png"
        r = run("import", "-window", "root", str(png), cwd=work, env=env)
        if r.returncode != 0:
            return False, f"screenshot: {r.stderr.strip()}"
        shots.append(_pixels(png))
    a, b = shots
    background = np.array([48, 48, 48])
    view = (slice(60, 900), slice(300, 1200))  # the 3D view (right of the displays panel)
    fg = [np.any(np.abs(s[view] - background) > 40, axis=-1) for s in shots]
    robot_px = [int(f.sum()) for f in fg]
    moved = int(np.any(np.abs(a[view] - b[view]) > 40, axis=-1).sum())
    blend = 0.3 * np.array(ELLIPSOID_RGB) + 0.7 * background
    ell = int(np.all(np.abs(b[view] - blend) < 35, axis=-1).sum())
    ok = min(robot_px) > 500 and moved > 100 and ell > 50
    return ok, f"robot pixels {robot_px[0]}, {robot_px[1]}; changed {moved}; ellipsoid-coloured {ell}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keep", type=Path, default=None, help="work in DIR (kept) instead of a temporary folder")
    args = ap.parse_args()
    rows: list[tuple[str, str, str]] = []
    with ExitStack() as stack:
        if args.keep:
            args.keep.mkdir(parents=True, exist_ok=True)
            work = args.keep
        else:
            work = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="iscr-clients-")))
        procs = Procs()
        stack.callback(procs.stop_all)
        steps = [(EXE, "simulate", "--duration", "4", "--out", "rec", "--quiet"),
                 (EXE, "urdf", "--out", "robot.urdf"),
                 (EXE, "track", "rec", "--robot", str(ROOT / "datasets" / "robots" / "iscr.yaml"), "--out", "est.bag",
                  "--with-truth", "--quiet"),
                 (EXE, "smooth", "rec", "--robot", str(ROOT / "datasets" / "robots" / "iscr.yaml"), "--out",
                  "smoothed.bag", "--with-truth", "--quiet")]
        for step in steps:
            r = run(*step, cwd=work)
            if r.returncode != 0:
                print(f"{' '.join(step[1:])} failed: {r.stderr.strip()}", file=sys.stderr)
                return 1
        checks = [("check_urdf parses the URDF", ("check_urdf",), "liburdfdom-tools", lambda: check_urdf(work)),
                  ("rosparam YAML gives the URDF back", (SYSTEM_PYTHON,), "python3-yaml", lambda: check_yaml(work)),
                  ("ROS 1 rosbag reads every estimate bag", (SYSTEM_PYTHON,), "python3-rosbag",
                   lambda: check_rosbag(work, [work / "est.bag", work / "smoothed.bag"])),
                  ("RViz (Xvfb) shows the robot moving and the ellipsoids", ("rviz", "roscore", "Xvfb", "import"),
                   "rviz ros-core xvfb imagemagick", lambda: check_rviz(work, procs))]
        for name, tools, pkgs, fn in checks:
            gone = missing(*tools)
            if name.startswith("ROS 1 rosbag") and not gone and run(SYSTEM_PYTHON, "-c", "import rosbag",
                                                                      cwd=work).returncode != 0:
                gone = ["rosbag (python)"]
            if gone:
                rows.append((name, "NOT RUN", f"missing {', '.join(gone)}: apt-get install {pkgs}"))
                continue
            try:
                ok, detail = fn()
            except Exception as exc:  # a client that crashed is a failed check, reported in the table
                ok, detail = False, f"{type(exc).__name__}: {exc}"
            rows.append((name, "PASS" if ok else "FAIL", detail))
    w = max(len(r[0]) for r in rows)
    print(f"{'check':{w}s}  result   detail")
    for name, result, detail in rows:
        print(f"{name:{w}s}  {result:7s}  {detail}")
    return 0 if all(r[1] == "PASS" for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
