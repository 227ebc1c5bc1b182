"""``python -m services.supervisor``: the supervisor's CLI."""

import sys

from services.supervisor.cli import main

sys.exit(main())
