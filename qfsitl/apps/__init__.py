"""The apps: one module per ``qfsitl`` subcommand (processes and tools). No app imports
another; what they share lives below them in ``qfsitl.runtime`` and ``qfsitl.compose``."""
