"""The ``iscr-fusion`` command line (``datasets/README.md`` section 5).

Exit status 0 on success and 2 on bad input, with one error line on stderr and no traceback.
Nothing imports this package; it imports every other one.
"""

from __future__ import annotations

import sys

from ..errors import IscrFusionError
from .parser import build_parser

__all__ = ["build_parser", "main"]


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except IscrFusionError as exc:
        sys.stderr.write(f"iscr-fusion {args.command}: error: {exc}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write(f"iscr-fusion {args.command}: interrupted\n")
        return 130
