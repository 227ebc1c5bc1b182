"""``python -m services.sim``: the process."""

import sys

from services.sim.server import main

sys.exit(main())
