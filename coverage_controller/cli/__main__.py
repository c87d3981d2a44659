"""``python -m coverage_controller.cli``: the same as the ``covctl`` console script."""

import sys

from .main import main

sys.exit(main())
