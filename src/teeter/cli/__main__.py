"""``python -m teeter.cli`` runs the command line, as ``python -m teeter`` does."""

from teeter.cli import main

raise SystemExit(main())
