"""``python -m arnp_pyro``: the ``arnp`` command."""

import sys

from arnp_pyro.cli import main

sys.exit(main())
