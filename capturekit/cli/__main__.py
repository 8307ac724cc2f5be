"""``python -m capturekit.cli``: the same as the ``capturekit`` command."""

from capturekit.cli import main

main()
