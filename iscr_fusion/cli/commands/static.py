"""``iscr-fusion static``: the per-sample static solve (the seed's baseline) over a recording."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .. import arguments
from ..options import OutputOptions, RecordingOptions

if TYPE_CHECKING:
    from ..common import RunReport


def register(sub: Any) -> None:
    p = sub.add_parser("static", help="the per-sample static solve (the seed's baseline) over a recording",
                       description="Solves l(c) = l* per strings message (Gauss-Newton with the prior, the "
                                   "nearest encoder and tendon readings); no motion model.")
    arguments.estimator(p)
    p.set_defaults(func=run)


@dataclass(frozen=True)
class StaticOptions:
    """``static`` of a recording: what it reads and writes."""

    recording: RecordingOptions
    output: OutputOptions

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> StaticOptions:
        """The options of every recording of the command line (:meth:`for_input` picks one)."""
        return cls(RecordingOptions.from_args(args), OutputOptions.from_args(args))

    def for_input(self, bag: Path, out: Path | None, one: bool) -> StaticOptions:
        """These options for the recording ``bag`` written to ``out`` (``one``: the only input)."""
        return replace(self, recording=self.recording.of(bag), output=self.output if one else
                       self.output.elsewhere(out))


def run(args: argparse.Namespace) -> int:
    from ..batch import BatchOptions, run_batch
    from ..common import print_report
    opts = StaticOptions.from_args(args)
    return run_batch("static", BatchOptions.from_args(args, opts.recording.shared_inputs()), opts.for_input,
                     run_one, print_report)



def run_one(opts: StaticOptions) -> RunReport:
    """Solve one recording into ``--out``."""
    from ..common import finish_report, prepare, read_prepared
    prepared = prepare(opts.recording, opts.output)  # the pre-flight first: a refused run ends before the imports
    from ...estimation.replay import run_static
    from ..progress import Progress
    rec = read_prepared(opts.recording, prepared, truth=opts.output.viewer)
    with Progress("static", quiet=opts.output.quiet, unit="msg") as bar:
        res = run_static(prepared.robot, rec.measurements, progress=bar.callback)
    return finish_report(opts.output, prepared.outputs, prepared.robot, rec, res)


def summary_row(report: RunReport) -> dict[str, str]:
    """This command's row of the multi-recording table."""
    from ..batch import estimator_row
    return estimator_row(report)
