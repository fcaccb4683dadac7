"""``python -m qfsitl`` is the ``qfsitl`` command."""

from qfsitl.cli import console

console()
