"""``python -m qfsitl`` is the ``qfsitl`` command."""

import sys

from qfsitl.cli import main

sys.exit(main())
