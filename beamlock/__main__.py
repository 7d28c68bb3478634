"""python -m beamlock: the same as the `beamlock` command."""

import sys

from beamlock.cli import main

sys.exit(main())
