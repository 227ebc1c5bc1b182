"""``python -m services.arm``: the process."""

import sys

from services.arm.node import main

sys.exit(main())
