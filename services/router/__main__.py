"""``python -m services.router``: the process."""

import sys

from services.router.node import main

sys.exit(main())
