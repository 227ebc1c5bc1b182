"""``python -m services.tools.render``: the clipfix-render command."""

import sys

from services.tools.render.cli import main

sys.exit(main())
