"""``python -m mjcomm ...`` is the same as the ``mjcomm`` console script."""

from mjcomm.cli import main

main()
