"""``python -m magflex``: the same as the ``magflex`` command."""
import sys

from .cli import main

sys.exit(main())
