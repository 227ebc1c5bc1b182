"""``python -m services.tools.bench``: the benchmarks."""

import sys

from services.tools.bench.cli import main

sys.exit(main())
