"""``python -m clustersync.cli``: the ``clustersync`` command."""

import sys

from . import main

sys.exit(main())
