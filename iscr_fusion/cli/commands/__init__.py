"""One module per subcommand; each has ``register(subparsers)`` and ``run(args) -> exit status``.

:data:`COMMANDS` lists them in the order ``iscr-fusion --help`` shows.
"""

from __future__ import annotations

from . import analyze, demo, evaluate, simulate, smooth, static, summary, track, tune

COMMANDS = [summary, analyze, simulate, track, smooth, static, tune, evaluate, demo]
