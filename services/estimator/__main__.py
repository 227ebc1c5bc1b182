"""``python -m services.estimator``: the process."""

import sys

from services.estimator.node import main

sys.exit(main())
