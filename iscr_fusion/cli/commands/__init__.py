"""One module per subcommand; each has ``register(subparsers)`` and ``run(args) -> exit status``.

:data:`COMMANDS` lists them in the order ``iscr-fusion --help`` shows.
"""

from __future__ import annotations

from . import (
    analyze,
    demo,
    design,
    evaluate,
    export,
    prior,
    ros,
    ros_play,
    simulate,
    smooth,
    static,
    summary,
    track,
    tune,
    urdf,
)

COMMANDS = [summary, analyze, design, simulate, track, smooth, static, tune, prior, evaluate, export, demo, urdf,
            ros, ros_play]
