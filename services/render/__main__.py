"""``python -m services.render``: the clipfix-render command."""

import sys

from services.render.cli import main

sys.exit(main())
