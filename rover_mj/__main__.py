"""``python -m rover_mj`` = the ``rover-mj`` command."""

from .cli import main

raise SystemExit(main())
