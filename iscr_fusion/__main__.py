"""``python -m iscr_fusion`` runs the command line."""

from .cli import main

raise SystemExit(main())
