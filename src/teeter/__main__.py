"""``python -m teeter`` (and ``torchrun -m teeter``) runs the command line."""

from teeter.cli import main

raise SystemExit(main())
