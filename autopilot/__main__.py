"""``python -m autopilot`` is the ``fleetpilot`` command."""

import sys

from autopilot.cli import main

sys.exit(main())
