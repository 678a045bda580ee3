"""``python -m cagetrack.app``: the ``cagetrack`` command."""

from cagetrack.app.cli import main

main()
