"""``python -m mpcbench.cli``: the same as the ``mpcbench`` command."""

import sys

from . import main

sys.exit(main())
