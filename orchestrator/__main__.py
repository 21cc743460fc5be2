"""`python -m heli3dof`: the `heli3dof` command (heli3dof.cli)."""

import sys

from .cli import main

sys.exit(main())
