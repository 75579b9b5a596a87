"""``python -m fibercouple.cli``."""

from fibercouple.cli import main

main()
