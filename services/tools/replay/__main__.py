"""``python -m services.tools.replay``: the command."""

import sys

from services.tools.replay.cli import main

sys.exit(main())
