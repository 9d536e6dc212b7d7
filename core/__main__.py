"""``python -m vln``: the ``vln`` command, for launchers that start modules (``torchrun -m vln run``)."""

from vln.cli import main

main()
