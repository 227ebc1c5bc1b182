"""``python -m services.launch``: the process."""

import sys

from services.launch.cli import main

sys.exit(main())
