"""``python -m reachbench.cli``: the ``reachbench`` command."""

import sys

from reachbench.cli import main

sys.exit(main())
