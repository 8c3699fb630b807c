"""``python -m sb3_rmbil``: see :mod:`sb3_rmbil.cli`."""

from sb3_rmbil.cli import main

main()
