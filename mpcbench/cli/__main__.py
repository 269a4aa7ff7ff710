"""``python -m mpcbench.cli``: the same as the ``mpcbench`` command."""

import sys

from . import console

sys.exit(console())
