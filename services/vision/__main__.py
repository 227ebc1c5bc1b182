"""``python -m services.vision``: the process."""

import sys

from services.vision.node import main

sys.exit(main())
