"""Uncertainty in rerun (0.41): 3D backbone, covariance ellipsoids, string paths, time series.

Entities (all in the robot's base frame, on the ``ros_time`` timeline of the bag stamps and a
``time`` timeline in seconds from the first estimate):

* ``world/backbone`` estimated backbone (line strip); ``world/truth/backbone`` the truth when known;
* ``world/ellipsoids`` ``n``-sigma position ellipsoids at backbone points; ``world/tip/ellipsoid``
  at the tip: half-sizes ``n sqrt(lambda_i)`` along the eigenvectors of the 3x3 covariance;
* ``world/strings`` the string paths ``p + R r`` along the estimated backbone;
* ``world/base`` and ``world/joints`` frame axes;
* ``plots/state/<name>/{mean,upper,lower}`` (mean and mean +- 2 sigma) every coefficient and joint angle with its band;
* ``plots/strings/<name>/{measured,predicted}``; ``plots/rejected/<name>`` rejected readings;
* ``plots/nis/{nis,bound}`` NIS per update and its 97.5% chi-square bound.

Time series go in bulk with ``send_columns``; the 3D geometry is logged once per estimate.
"""

from __future__ import annotations

import os
import shutil
import socket
import sys
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import numpy as np

MIMALLOC_ARENA_RESERVE = "64MiB"
"""Address space rerun's allocator (mimalloc) reserves per arena, unless the environment sets it:
its default (1 GiB) alone took a live session with the compiled kinematics past a 2 GiB limit."""
os.environ.setdefault("MIMALLOC_ARENA_RESERVE", MIMALLOC_ARENA_RESERVE)  # read when rerun loads

import rerun as rr  # noqa: E402
import rerun.blueprint as rrb  # noqa: E402
from scipy.stats import chi2  # noqa: E402

from .._typing import Array, IntArray  # noqa: E402
from ..conventions import POINTS_PER_SEGMENT  # noqa: E402
from ..errors import IscrFusionError  # noqa: E402
from ..estimation.tracker import TrackEstimate  # noqa: E402
from ..estimation.types import Estimate, RunResult  # noqa: E402
from ..kinematics.lie import quaternion_xyzw  # noqa: E402
from ..kinematics.robot import Robot  # noqa: E402

APP_ID = "iscr_fusion"
ELLIPSOID_STRIDE = 5  # an ellipsoid at every 5th backbone point (and the last one of each segment)


def ellipsoid(cov: Array, sigma: float) -> tuple[Array, Array]:
    """Half-sizes ``sigma sqrt(eig)`` (3,) and quaternion ``xyzw`` of a 3x3 covariance's ellipsoid."""
    w, V = np.linalg.eigh(0.5 * (cov + cov.T))
    if np.linalg.det(V) < 0:
        V[:, 0] = -V[:, 0]
    return sigma * np.sqrt(np.clip(w, 0.0, None)), quaternion_xyzw(V)


def blueprint() -> rrb.Blueprint:
    """3D view on the left, grouped time series on the right."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/world", name="robot"),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/plots/state", name="states +-2 sigma"),
                rrb.TimeSeriesView(origin="/plots/strings", name="string readings"),
                rrb.TimeSeriesView(origin="/plots/nis", name="NIS / whitened residuals"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


VIEWER_FLUSH_TIMEOUT_S = 10.0


def check_viewer(url: str, timeout_s: float = 2.0) -> None:
    """Fail fast (``IscrFusionError``) when nothing listens at a viewer URL such as
    ``rerun+http://127.0.0.1:9876/proxy``."""
    u = urlparse(url.replace("rerun+", "", 1))
    if not u.hostname:
        raise IscrFusionError(f"--connect needs a viewer URL like rerun+http://127.0.0.1:9876/proxy, got {url!r}")
    try:
        with socket.create_connection((u.hostname, u.port or 9876), timeout=timeout_s):
            pass
    except OSError as exc:
        raise IscrFusionError(f"cannot reach the rerun viewer at {url} ({exc.strerror or exc})") from None


def check_display() -> None:
    """``--spawn`` opens a window: refuse at once on a Linux machine without a display."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise IscrFusionError("--spawn needs a display (neither DISPLAY nor WAYLAND_DISPLAY is set); "
                              "write --rrd FILE.rrd or --connect to a viewer elsewhere")


FILE_FLUSH_TIMEOUT_S = 30.0
"""Longest wait for the tail of an ``.rrd`` to reach the file (the writer thread of rerun stops for
good on a write error, e.g. a full disk, and an unbounded flush would then wait forever)."""


def close_stream(rec: rr.RecordingStream, viewer: bool) -> None:
    """Flush (bounded in time) and disconnect."""
    try:
        rec.flush(timeout_sec=VIEWER_FLUSH_TIMEOUT_S if viewer else FILE_FLUSH_TIMEOUT_S)
    except RuntimeError as exc:
        first = (str(exc).splitlines() or ["no answer"])[0]
        what = "the rerun viewer stopped answering" if viewer else \
            "the rerun recording could not be written completely (a full disk or a file-size limit?)"
        raise IscrFusionError(f"{what} ({first}); nothing written") from None
    finally:
        rec.disconnect()


def open_stream(rrd: Path | None = None, spawn: bool = False, connect: str | None = None,
                recording_id: str | None = None) -> rr.RecordingStream:
    """A recording stream to the requested viewers (a spawned one, a gRPC URL); ``rrd`` must be
    None: files are written by :func:`log_run` from memory (:func:`memory_stream`)."""
    if rrd is not None:
        raise ValueError("open_stream streams to viewers; write an .rrd with log_run")
    if connect:
        check_viewer(connect)
    if spawn:
        check_display()
    rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
    sinks: list[rr.FileSink | rr.GrpcSink] = []
    if spawn:
        here = Path(sys.executable).parent / "rerun"  # the viewer installed with rerun-sdk in this environment
        exe = str(here) if here.exists() else shutil.which("rerun")
        try:
            rr.spawn(connect=False, executable_path=exe, recording=rec)
        except RuntimeError as exc:
            raise IscrFusionError(f"cannot start the rerun viewer ({str(exc).strip().splitlines()[0]})") from None
        sinks.append(rr.GrpcSink())
    if connect:
        sinks.append(rr.GrpcSink(connect))
    if sinks:
        rec.set_sinks(*sinks)
    _prologue(rec)
    return rec


def memory_stream(recording_id: str | None = None) -> tuple[rr.RecordingStream, rr.MemoryRecording]:
    """A recording stream kept in memory, for an ``.rrd`` that :func:`write_rrd` writes.

    Files are not written by rerun's own file sink: its writer thread stops for good on a write
    error (a full disk) and only logs it, and flushing it then waits forever."""
    rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
    mem = rec.memory_recording()
    _prologue(rec)
    return rec, mem


def write_rrd(rec: rr.RecordingStream, mem: rr.MemoryRecording, path: Path) -> None:
    """Flush a :func:`memory_stream` and write its bytes to ``path`` (an ``OSError`` on failure)."""
    try:
        rec.flush(timeout_sec=FILE_FLUSH_TIMEOUT_S)
    except RuntimeError as exc:
        raise IscrFusionError(f"the rerun recording could not be encoded ({(str(exc).splitlines() or [''])[0]})") \
            from None
    data = mem.drain_as_bytes()
    rec.disconnect()
    with open(path, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def _prologue(rec: rr.RecordingStream) -> None:
    rec.send_blueprint(blueprint())
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)


def _axes(rec: rr.RecordingStream, path: str, frames: list[Array], scale: float, static: bool = False) -> None:
    origins = np.repeat(np.array([F[:3, 3] for F in frames]), 3, axis=0)
    vectors = np.concatenate([F[:3, :3].T * scale for F in frames])
    colors = np.tile([[230, 40, 40], [40, 200, 40], [40, 80, 230]], (len(frames), 1))
    rec.log(path, rr.Arrows3D(vectors=vectors, origins=origins, colors=colors), static=static)


def string_paths(robot: Robot, frames: Array, points_per_segment: int) -> list[Array]:
    """Polylines ``p + R r`` of every string along backbone frames (``points_per_segment`` per segment)."""
    out = []
    for i, seg in enumerate(robot.segments):
        F = frames[i * points_per_segment:(i + 1) * points_per_segment]
        s = np.linspace(0.0, seg.length, points_per_segment)
        for p in seg.strings.paths:
            keep = s <= p.end + 1e-12
            r, _ = p.routing.offsets(s[keep])
            out.append(F[keep, :3, 3] + np.einsum("kij,kj->ki", F[keep, :3, :3], r))
    return out


def log_estimate(rec: rr.RecordingStream, robot: Robot, est: Estimate, sigma: float, t0_ns: int,
                 points_per_segment: int, truth_backbone: Array | None = None) -> None:
    """The 3D part of one estimate (see the module docstring)."""
    rec.set_time("ros_time", timestamp=np.datetime64(int(est.t_ns), "ns"))
    rec.set_time("time", duration=(est.t_ns - t0_ns) * 1e-9)
    pts = est.backbone[:, :3, 3]
    rec.log("world/backbone", rr.LineStrips3D([pts], colors=[[255, 140, 0]], radii=0.002))
    if est.backbone_cov is not None:
        idx = sorted(set(range(0, len(pts), ELLIPSOID_STRIDE)) |
                     {k * points_per_segment - 1 for k in range(1, len(robot.segments) + 1)})
        hs, qs = zip(*(ellipsoid(est.backbone_cov[i], sigma) for i in idx))
        rec.log("world/ellipsoids", rr.Ellipsoids3D(centers=pts[idx], half_sizes=np.array(hs),
                                                    quaternions=[rr.Quaternion(xyzw=q) for q in qs],
                                                    colors=[[255, 200, 0, 120]],
                                                    fill_mode=rr.components.FillMode.MajorWireframe))
    h, q = ellipsoid(est.tip_cov[:3, :3], sigma)
    rec.log("world/tip/ellipsoid", rr.Ellipsoids3D(centers=[est.tip[:3, 3]], half_sizes=[h],
                                                   quaternions=[rr.Quaternion(xyzw=q)], colors=[[255, 60, 60]],
                                                   fill_mode=rr.components.FillMode.MajorWireframe,
                                                   labels=[f"tip {sigma:g} sigma"]))
    rec.log("world/strings", rr.LineStrips3D(string_paths(robot, est.backbone, points_per_segment),
                                             colors=[[90, 160, 255]], radii=0.0007))
    _axes(rec, "world/joints", [F for _, F in robot.joint_frames(est.mean[: robot.state_size])], 0.04)
    if truth_backbone is not None and len(truth_backbone):
        rec.log("world/truth/backbone", rr.LineStrips3D([truth_backbone[:, :3, 3]], colors=[[60, 200, 90]],
                                                        radii=0.0012))


SMOOTHED_COLOR = [170, 70, 240]
"""The fixed-lag smoother's stream (``--lag``) is drawn in this colour beside the EKF's orange."""


def log_smoothed(rec: rr.RecordingStream, est: Estimate, sigma: float, t0_ns: int) -> None:
    """The fixed-lag smoother's estimate (``--lag``) at its own stamp: its backbone, its tip ellipsoid
    and its state's mean under ``world/smoothed`` and ``plots/smoothed``, in :data:`SMOOTHED_COLOR`."""
    rec.set_time("ros_time", timestamp=np.datetime64(int(est.t_ns), "ns"))
    rec.set_time("time", duration=(est.t_ns - t0_ns) * 1e-9)
    rec.log("world/smoothed/backbone", rr.LineStrips3D([est.backbone[:, :3, 3]], colors=[SMOOTHED_COLOR],
                                                       radii=0.0016))
    h, q = ellipsoid(est.tip_cov[:3, :3], sigma)
    rec.log("world/smoothed/tip", rr.Ellipsoids3D(centers=[est.tip[:3, 3]], half_sizes=[h],
                                                  quaternions=[rr.Quaternion(xyzw=q)], colors=[SMOOTHED_COLOR],
                                                  fill_mode=rr.components.FillMode.MajorWireframe,
                                                  labels=[f"smoothed tip {sigma:g} sigma"]))


def log_smoothed_series(rec: rr.RecordingStream, names: list[str], smoothed: list[Estimate], t0_ns: int) -> None:
    """The smoothed stream's state means, in bulk, under ``plots/smoothed/state``."""
    if not smoothed:
        return
    t = np.array([e.t_ns for e in smoothed], dtype=np.int64)
    means = np.array([e.mean for e in smoothed])
    for i, name in enumerate(names):
        path = f"plots/smoothed/state/{name}/mean"
        _series(rec, path, t, means[:, i], t0_ns)
        rec.log(path, rr.SeriesLines(colors=[SMOOTHED_COLOR], names=[f"{name} smoothed"], widths=1.5), static=True)


def _series(rec: rr.RecordingStream, path: str, t_ns: IntArray, values: Array, t0_ns: int) -> None:
    ok = np.isfinite(values)
    if not ok.any():
        return
    rec.send_columns(path, indexes=[rr.TimeColumn("ros_time", timestamp=t_ns[ok].astype("datetime64[ns]")),
                                    rr.TimeColumn("time", duration=(t_ns[ok] - t0_ns) * 1e-9)],
                     columns=rr.Scalars.columns(scalars=values[ok]))


def log_series(rec: rr.RecordingStream, robot: Robot, res: RunResult, t0_ns: int) -> None:
    """All time series of a run, in bulk."""
    t = np.array(res.t_ns, dtype=np.int64)
    if not len(t):
        return
    means = np.array(res.means)
    std = np.sqrt(np.clip(np.array([np.diag(P) for P in res.covs]), 0.0, None))
    for i, name in enumerate(res.state_names):
        base = f"plots/state/{name}"
        _series(rec, f"{base}/mean", t, means[:, i], t0_ns)
        _series(rec, f"{base}/upper", t, means[:, i] + 2 * std[:, i], t0_ns)
        _series(rec, f"{base}/lower", t, means[:, i] - 2 * std[:, i], t0_ns)
        rec.log(f"{base}/mean", rr.SeriesLines(colors=[[255, 140, 0]], names=[name], widths=1.5), static=True)
        for b in ("upper", "lower"):
            rec.log(f"{base}/{b}", rr.SeriesLines(colors=[[255, 140, 0, 90]], names=[f"{name} {b}"], widths=0.7),
                    static=True)
    for name in robot.string_names:
        meas = np.array([m.get(name, np.nan) for m in res.measured]) if res.measured else np.full(len(t), np.nan)
        pred = np.array([p.get(name, np.nan) for p in res.predicted]) if res.predicted else np.full(len(t), np.nan)
        _series(rec, f"plots/strings/{name}/measured", t, meas, t0_ns)
        _series(rec, f"plots/strings/{name}/predicted", t, pred, t0_ns)
        rec.log(f"plots/strings/{name}/measured", rr.SeriesPoints(markers="circle", marker_sizes=1.5,
                                                                  names=[f"{name} measured"]), static=True)
        rec.log(f"plots/strings/{name}/predicted", rr.SeriesLines(names=[f"{name} predicted"]), static=True)
        rej = np.array([m.get(name, np.nan) if name in r else np.nan for m, r in zip(res.measured, res.rejected)]) \
            if res.rejected and res.measured else np.full(len(t), np.nan)
        if np.isfinite(rej).any():
            _series(rec, f"plots/rejected/{name}", t, rej, t0_ns)
            rec.log(f"plots/rejected/{name}", rr.SeriesPoints(
                markers="cross", colors=[[230, 0, 0]], marker_sizes=4.0, names=[f"{name} rejected"]), static=True)
    if res.nis and res.method.startswith("ekf"):
        # one NIS per update; place them at the estimate times they precede (the last one per time)
        d2 = np.array([a for a, _ in res.nis[-len(t):]])
        dof = np.array([b for _, b in res.nis[-len(t):]])
        _series(rec, "plots/nis/nis", t[-len(d2):], d2, t0_ns)
        _series(rec, "plots/nis/bound", t[-len(d2):], np.asarray(chi2.ppf(0.975, dof), dtype=float), t0_ns)
        rec.log("plots/nis/nis", rr.SeriesLines(names=["NIS"]), static=True)
        rec.log("plots/nis/bound", rr.SeriesLines(names=["chi2 97.5%"], colors=[[200, 0, 0]]), static=True)
    elif res.innovations:
        sig = {p.name: p.sigma for s in robot.segments for p in s.strings.paths}
        w2 = np.array([sum((v / sig[k]) ** 2 for k, v in inn.items() if k in sig) for inn in res.innovations])
        dof = np.array([sum(1 for k in inn if k in sig) for inn in res.innovations])
        _series(rec, "plots/nis/whitened_residual", t, w2, t0_ns)
        _series(rec, "plots/nis/bound", t, chi2.ppf(0.975, np.maximum(dof, 1)), t0_ns)
        rec.log("plots/nis/whitened_residual", rr.SeriesLines(names=["string residual chi2"]), static=True)
        rec.log("plots/nis/bound", rr.SeriesLines(names=["chi2 97.5%"], colors=[[200, 0, 0]]), static=True)


def _partial(rrd: Path) -> Path:
    """The temporary path an ``.rrd`` is written to before it is moved into place."""
    return Path(rrd).parent / f".{Path(rrd).name}.partial-{os.getpid()}"


def log_run(robot: Robot, res: RunResult, ests: list[Estimate], truth_backbone: dict[int, Array] | None = None,
            rrd: Path | None = None, spawn: bool = False, connect: str | None = None, sigma: float = 2.0,
            points_per_segment: int = POINTS_PER_SEGMENT, smoothed: list[Estimate] | None = None) -> None:
    """Write a whole run to rerun (file and/or viewer); the file appears only when complete.

    ``smoothed``: a fixed-lag smoother's stream beside the EKF (``--lag``), drawn beside it
    (:func:`log_smoothed`).
    ``truth_backbone`` (``t_ns -> (N, 4, 4)``, simulated recordings) is drawn beside the estimate.
    The file is encoded in memory and written here (an ``OSError`` on a full disk; nothing is
    left); viewers get their own stream."""
    truth = truth_backbone or {}
    streams: list[rr.RecordingStream] = []
    viewer = open_stream(None, spawn, connect) if spawn or connect else None
    if viewer is not None:
        streams.append(viewer)
    file = memory_stream() if rrd is not None else None
    if file is not None:
        streams.append(file[0])
    try:
        t0 = int(res.t_ns[0]) if res.t_ns else 0
        pps = len(ests[0].backbone) // max(len(robot.segments), 1) if ests else points_per_segment
        for rec in streams:
            _axes(rec, "world/base", [np.eye(4)], 0.08, static=True)
            for est in ests:
                log_estimate(rec, robot, est, sigma, t0, pps, truth.get(est.t_ns))
            for est in smoothed or []:
                log_smoothed(rec, est, sigma, t0)
            log_series(rec, robot, res, t0)
            log_smoothed_series(rec, res.state_names, smoothed or [], t0)
        if viewer is not None:
            close_stream(viewer, viewer=True)
            viewer = None
        if file is not None and rrd is not None:
            tmp = _partial(rrd)
            try:
                write_rrd(*file, tmp)
                os.replace(tmp, rrd)
            finally:
                tmp.unlink(missing_ok=True)
            file = None
    finally:
        for rest in (viewer, file[0] if file is not None else None):
            if rest is not None:
                rest.disconnect()


class LiveViewer:
    """Logs estimates to a viewer as they arrive (``track --udp``), one call per estimate; the
    ``.rrd`` of a live session is written afterwards from its results (:func:`log_run`)."""

    def __init__(self, robot: Robot, rrd: Path | None = None, spawn: bool = False, connect: str | None = None,
                 sigma: float = 2.0, points_per_segment: int = POINTS_PER_SEGMENT) -> None:
        self.robot = robot
        self.sigma = sigma
        self.pps = points_per_segment
        self.viewer = spawn or bool(connect)
        self.rec = open_stream(rrd, spawn, connect)
        _axes(self.rec, "world/base", [np.eye(4)], 0.08, static=True)
        self.t0: int | None = None

    def log(self, est: TrackEstimate) -> None:
        """Log one :class:`~iscr_fusion.estimation.tracker.TrackEstimate`."""
        if self.t0 is None:
            self.t0 = est.t_ns
        frames, covs = est.backbone(self.pps)
        e = Estimate(est.t_ns, est.mean, est.cov, est.tip, est.tip_cov, frames, covs)
        log_estimate(self.rec, self.robot, e, self.sigma, self.t0, self.pps)
        std = np.sqrt(np.clip(np.diag(est.cov), 0.0, None))
        for i, name in enumerate(est.robot.state_names):
            self.rec.log(f"plots/state/{name}/mean", rr.Scalars(est.mean[i]))
            self.rec.log(f"plots/state/{name}/upper", rr.Scalars(est.mean[i] + 2 * std[i]))
            self.rec.log(f"plots/state/{name}/lower", rr.Scalars(est.mean[i] - 2 * std[i]))
        if est.nis is not None:
            self.rec.log("plots/nis/nis", rr.Scalars(est.nis))
            self.rec.log("plots/nis/bound", rr.Scalars(float(chi2.ppf(0.975, est.nis_dof))))

    def log_smoothed(self, est: Any) -> None:
        """Log one estimate of the fixed-lag smoother beside the EKF (``t_ns``, ``mean``, ``cov``:
        :class:`~iscr_fusion.estimation.online.SmoothedState`), propagated to the tip and backbone."""
        from ..estimation.propagate import propagate
        e = propagate(self.robot, [est.t_ns], [est.mean], [est.cov], self.robot.state_size, self.pps)[0]
        log_smoothed(self.rec, e, self.sigma, self.t0 if self.t0 is not None else est.t_ns)
        for i, name in enumerate(self.robot.state_names):
            self.rec.log(f"plots/smoothed/state/{name}/mean", rr.Scalars(est.mean[i]))

    def close(self) -> None:
        """Flush (bounded in time) and disconnect."""
        close_stream(self.rec, self.viewer)
