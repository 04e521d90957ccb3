"""``python -m sdre_tune``: the same as the ``sdre-tune`` console script."""

import sys

from sdre_tune.cli import main

sys.exit(main())
