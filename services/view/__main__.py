"""``python -m services.view``: the process."""

import sys

from services.view.node import main

sys.exit(main())
