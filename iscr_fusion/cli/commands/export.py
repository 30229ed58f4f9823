"""``iscr-fusion export``: an estimate bag's tip (and backbone) as TUM or CSV text for evo and spreadsheets."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

ExportFormat = Literal["tum", "csv"]
"""What ``export`` writes: a TUM trajectory of the tip, or CSV of the tip and the backbone."""
FORMAT_CHOICES: tuple[ExportFormat, ...] = ("tum", "csv")
"""The values of :data:`ExportFormat` (:data:`iscr_fusion.conventions.EXPORT_FORMATS`)."""


def register(sub: Any) -> None:
    from ...conventions import EXPORT_FORMATS as FORMATS
    p = sub.add_parser("export", help="write an estimate bag's tip trajectory (TUM) or tip and backbone (CSV)",
                       description="Reads an estimate bag (datasets/README.md section 4) and writes the tip pose "
                                   "per estimate as a TUM trajectory (t tx ty tz qx qy qz qw; evo_traj tum, "
                                   "evo_ape tum), or as CSV with the tip's position standard deviations and "
                                   "every backbone point (columns named in the header row).")
    p.add_argument("est_bag", type=Path, metavar="EST_BAG", help="estimate bag")
    p.add_argument("--format", choices=list(FORMATS), required=True, help="tum or csv")
    p.add_argument("--out", type=Path, required=True, metavar="FILE", help="output file (written atomically)")
    p.add_argument("--force", action="store_true", help="replace an existing output")
    p.set_defaults(func=run)


@dataclass(frozen=True)
class ExportOptions:
    """``export``: the estimate bag, the format, the output file and ``--force``."""

    est_bag: Path
    format: ExportFormat
    out: Path
    force: bool

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> ExportOptions:
        """From the parsed arguments."""
        from ..options import one_of
        return cls(Path(args.est_bag), one_of(args.format, FORMAT_CHOICES, "--format"), Path(args.out),
                   bool(args.force))


def run(args: argparse.Namespace) -> int:
    return export_command(ExportOptions.from_args(args))


def export_command(opts: ExportOptions) -> int:
    """Write the export (after the pre-flight); the exit status."""
    from ...errors import IscrFusionError
    from ..outputs import writing
    from ..preflight import bag_input, file_output, preflight
    outs = preflight([bag_input(opts.est_bag, "estimate bag")], [file_output(opts.out, "--out")], opts.force)
    from ...io.export import csv_text, tum_text
    from ...io.reader import read_estimates
    with outs, writing():
        track = read_estimates(opts.est_bag)
        if not len(track.t_ns):
            raise IscrFusionError(f"{opts.est_bag}: holds no estimates")
        text = tum_text(track) if opts.format == "tum" else csv_text(track)
        outs.staged(opts.out).write_text(text)
        outs.commit()
    print(f"wrote {opts.out} ({opts.format}, {len(track.t_ns)} estimates)")
    return 0
