"""The one pre-flight of every command: inputs and outputs are checked before any work starts.

Every subcommand of :data:`~iscr_fusion.cli.commands.COMMANDS` calls :func:`preflight` (directly or
through :meth:`~iscr_fusion.cli.options.OutputOptions.check`) before it reads or computes anything;
``tests/cli/test_options.py`` gives each one a missing robot description and expects this
module's one line.

A command lists what it reads (:class:`Input`: bags, the robot description, a scenario, a
truth bag, ...) and what it writes (:class:`Output`: bags, ``.rrd`` files, plot files, a
folder); :func:`preflight` refuses, with one line, every run that could lose data:

* an input that is missing, a symlink loop, a FIFO or a device (it would block or never end);
* an output that is, contains or lies inside an input (compared after resolving symlinks, and
  by inode), or that is, contains or lies inside another output of the same run -- with
  ``--force`` or not;
* an existing output without ``--force``; with ``--force``, an existing output that is neither
  a regular file nor an output this tool wrote earlier (a ROS 2 bag folder holding only its
  ``metadata.yaml`` and the files it lists, or an earlier demo output): never an arbitrary
  directory, a device or a symbolic link;
* a bag name that its storage cannot be read back from (a ROS 1 bag must end in ``.bag``, a
  ROS 2 bag folder must not);
* an output folder that does not exist or cannot be written (the staging folder of each output
  is created here, so a read-only folder, ``/proc`` or a missing permission fails now).

It returns the run's :class:`~iscr_fusion.cli.outputs.OutputSet`, which stages every output in
a temporary sibling and moves them all into place only when all are complete.  Commands added
later list their inputs and outputs the same way (``tests/cli/test_reliability_table.py``
holds the cases every command must pass).
"""

from __future__ import annotations

import os
import stat
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from ..errors import OutputError
from ..safeio import file_kind, read_text, stat_input
from ..yamlio import load_text
from .choices import Storage
from .outputs import OutputSet, remove_stale_staging

InputKind = Literal["file", "bag"]
"""What an :class:`Input` is: :data:`FILE` or :data:`BAG`."""
OutputKind = Literal["bag", "file", "folder", "demo", "journal"]
"""What an :class:`Output` is: :data:`OUT_BAG`, :data:`OUT_FILE`, :data:`OUT_FOLDER`, :data:`OUT_DEMO` or
:data:`OUT_JOURNAL`."""

FILE: InputKind = "file"
"""An input read as one regular file (robot description, scenario, ``.msg``, journal)."""
BAG: InputKind = "bag"
"""An input bag: a ROS 1 ``.bag`` file or a ROS 2 bag folder."""

OUT_BAG: OutputKind = "bag"
"""An output bag of ``storage`` (a ``.bag`` file for ROS 1, else a folder)."""
OUT_FILE: OutputKind = "file"
"""An output file (``.rrd``, a PNG, ``summary.md``)."""
OUT_FOLDER: OutputKind = "folder"
"""An output folder the command creates whole (refused when it exists, ``--force`` or not)."""
OUT_DEMO: OutputKind = "demo"
"""The demo's output folder: replaced when it is empty or an earlier demo output."""
OUT_JOURNAL: OutputKind = "journal"
"""A live session's journal: never replaced (it may hold an earlier session's data)."""


@dataclass(frozen=True)
class Input:
    """Something a command reads: ``path``, what it is for the messages (``role``, e.g.
    ``robot description``) and its ``kind`` (:data:`FILE` or :data:`BAG`)."""

    path: Path
    role: str
    kind: InputKind = FILE


@dataclass(frozen=True)
class Output:
    """Something a command writes: ``path``, the flag that names it (``flag``, e.g. ``--out``),
    its ``kind`` (:data:`OUT_BAG`, :data:`OUT_FILE`, ...) and, for bags, the ``storage``."""

    path: Path
    flag: str
    kind: OutputKind = OUT_FILE
    storage: Storage | None = None


def _where(path: Path) -> Path:
    """The absolute path with every symlink resolved (also a final symlink), for comparisons."""
    try:
        return Path(os.path.abspath(path)).resolve(strict=False)
    except (RuntimeError, OSError) as exc:  # a symlink loop (RuntimeError before Python 3.13)
        raise OutputError(f"{path}: cannot resolve the path ({exc})") from None


def _inside(a: Path, b: Path) -> bool:
    """Whether ``a`` lies strictly inside the folder ``b``."""
    return a != b and b in a.parents


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except (OSError, ValueError):
        return False


def check_input(inp: Input) -> os.stat_result:
    """An input exists and is a regular file (or, for a bag, a folder); one line otherwise."""
    st = stat_input(inp.path, inp.role, OutputError)
    if inp.kind == BAG and stat.S_ISDIR(st.st_mode):
        return st
    if not stat.S_ISREG(st.st_mode):
        want = "a .bag file or a ROS 2 bag folder" if inp.kind == BAG else "a file"
        raise OutputError(f"{inp.path}: the {inp.role} is a {file_kind(st.st_mode)}, not {want}")
    return st


def earlier_bag_folder(path: Path) -> bool:
    """A ROS 2 bag folder: ``metadata.yaml`` and nothing but the files it lists."""
    try:
        meta = path / "metadata.yaml"
        info = load_text(read_text(meta, "bag metadata", OutputError), meta, OutputError)["rosbag2_bagfile_information"]
        files = {f for f in info["relative_file_paths"] if isinstance(f, str)}
        return all(e.name == "metadata.yaml" or e.name in files for e in path.iterdir())
    except (OutputError, KeyError, TypeError, OSError):
        return False


DEMO_ENTRIES = {"summary.md", "table.md", "design_table.md", "recording", "ekf", "smoother", "static", "ekf.rrd",
                "smoother.rrd", "plots", "ekf_tuned", "smoother_tuned", "designed"}
"""What an earlier demo output holds (:mod:`iscr_fusion.cli.demo`)."""


def earlier_demo_folder(path: Path) -> bool:
    """An empty folder, or an earlier demo output: ``summary.md`` and only the demo's entries."""
    try:
        names = {e.name for e in path.iterdir()}
    except OSError:
        return False
    return not names or ("summary.md" in names and names <= DEMO_ENTRIES)


def _check_name(out: Output) -> None:
    name = out.path.name
    if not name or name in (".", ".."):
        raise OutputError(f"{out.path}: {out.flag} needs a file or folder name")
    if out.kind == OUT_BAG and out.storage == "ros1" and out.path.suffix != ".bag":
        raise OutputError(f"{out.path}: a ROS 1 bag ({out.flag} with --storage ros1) must end in .bag")
    if out.kind == OUT_BAG and out.storage not in (None, "ros1") and out.path.suffix == ".bag":
        raise OutputError(f"{out.path}: a ROS 2 bag folder ({out.storage}) must not end in .bag "
                          "(readers take it for a ROS 1 file); use --storage ros1 or another name")


def _check_replace(out: Output, force: bool) -> None:
    """An existing output may be replaced only with ``force``, and only if it is a regular file
    or an earlier output of this tool."""
    try:
        st = os.lstat(out.path)
    except FileNotFoundError:
        return
    except OSError as exc:
        raise OutputError(f"{out.path}: cannot use as {out.flag} ({exc.strerror or exc})") from None
    mode = st.st_mode
    if out.kind == OUT_JOURNAL:
        raise OutputError(f"{out.path}: a journal of an earlier live session is there (it may hold the only copy "
                          "of that session): recover it with 'iscr-fusion track JOURNAL --robot ROBOT.yaml "
                          "--out BAG' or move it away; never replaced, --force or not")
    if out.kind == OUT_DEMO:
        if stat.S_ISDIR(mode) and earlier_demo_folder(out.path):
            return
        raise OutputError(f"{out.path}: exists and is not an earlier demo output (no summary.md); "
                          "choose another --out")
    if out.kind == OUT_FOLDER:
        raise OutputError(f"{out.path}: exists already; {out.flag} must name a new folder "
                          "(or an existing one, whose files are then replaced one by one with --force)")
    if not force:
        raise OutputError(f"{out.path}: exists already (use --force to replace it)")
    if stat.S_ISLNK(mode):
        raise OutputError(f"{out.path}: is a symbolic link; not replaced, --force or not")
    if stat.S_ISREG(mode):
        return
    if stat.S_ISDIR(mode):
        if out.kind == OUT_BAG and earlier_bag_folder(out.path):
            return
        raise OutputError(f"{out.path}: is a folder that is not an earlier iscr-fusion output (a ROS 2 bag "
                          "folder with only its own files); not replaced, --force or not")
    raise OutputError(f"{out.path}: is a {file_kind(mode)}; not replaced, --force or not")


def preflight(inputs: Iterable[Input | None], outputs: Iterable[Output | None], force: bool = False) -> OutputSet:
    """Check every input and output of a run before any work (see the module docstring).

    ``None`` entries (an optional flag not given) are skipped.  Returns the run's
    :class:`~iscr_fusion.cli.outputs.OutputSet` with a staging folder for every output
    (journals are not staged: they are written in place).

    Raises
    ------
    OutputError
        naming the first input or output that cannot be used.
    """
    ins = [i for i in inputs if i is not None]
    outs = [o for o in outputs if o is not None]
    for i in ins:
        check_input(i)
    in_where = [_where(i.path) for i in ins]
    out_where: list[Path] = []
    for o in outs:
        _check_name(o)
        w = _where(o.path)
        for inp, iw in zip(ins, in_where):
            if w == iw or _same_file(o.path, inp.path):
                raise OutputError(f"{o.path}: {o.flag} would replace the {inp.role} ({inp.path})")
            if _inside(iw, w):
                raise OutputError(f"{o.path}: {o.flag} contains the {inp.role} ({inp.path}); not replaced")
            if _inside(w, iw):
                raise OutputError(f"{o.path}: {o.flag} lies inside the {inp.role} ({inp.path})")
        for prev, pw in zip(outs, out_where):
            if w == pw:
                raise OutputError(f"{o.path}: {o.flag} and {prev.flag} name the same path")
            if _inside(w, pw) or _inside(pw, w):
                inner, outer = (o, prev) if _inside(w, pw) else (prev, o)
                raise OutputError(f"{inner.path}: {inner.flag} lies inside {outer.flag} ({outer.path})")
        out_where.append(w)
    for o in outs:
        parent = o.path.parent
        try:
            pst = os.stat(parent)
        except OSError as exc:
            reason = "no such directory" if isinstance(exc, FileNotFoundError) else (exc.strerror or str(exc))
            raise OutputError(f"{parent}: cannot write {o.flag} there ({reason})") from None
        if not stat.S_ISDIR(pst.st_mode):
            raise OutputError(f"{parent}: is a {file_kind(pst.st_mode)}, not a folder for {o.flag}")
        _check_replace(o, force)
    staged = [o for o in outs if o.kind != OUT_JOURNAL]
    for o in staged:
        remove_stale_staging(o.path)
    by_path = {o.path: o for o in staged}
    return OutputSet([o.path for o in staged], [o.flag for o in staged],
                     recheck=lambda p: _check_replace(by_path[p], force))


def bag_output(path: Path | None, storage: Storage, flag: str = "--out") -> Output | None:
    """The :class:`Output` of an output bag (None when not asked for)."""
    return None if path is None else Output(path, flag, OUT_BAG, storage)


def file_output(path: Path | None, flag: str) -> Output | None:
    """The :class:`Output` of an output file (None when not asked for)."""
    return None if path is None else Output(path, flag, OUT_FILE)


def file_input(path: Path | None, role: str) -> Input | None:
    """The :class:`Input` of a file (None when not given)."""
    return None if path is None else Input(path, role, FILE)


def bag_input(path: Path | None, role: str = "input bag") -> Input | None:
    """The :class:`Input` of a bag (None when not given)."""
    return None if path is None else Input(path, role, BAG)


def files_in(folder: Path, names: Sequence[str], flag: str) -> list[Output]:
    """Outputs for files ``names`` in ``folder``: one :data:`OUT_FOLDER` output when the folder
    does not exist yet (it is then created whole), else one :data:`OUT_FILE` per file."""
    if not folder.exists() and not folder.is_symlink():
        return [Output(folder, flag, OUT_FOLDER)]
    try:
        mode = os.stat(folder).st_mode
    except OSError as exc:
        raise OutputError(f"{folder}: cannot use as {flag} ({exc.strerror or exc})") from None
    if not stat.S_ISDIR(mode):
        raise OutputError(f"{folder}: {flag} names a {file_kind(mode)}, not a folder")
    return [Output(folder / n, flag, OUT_FILE) for n in names]
