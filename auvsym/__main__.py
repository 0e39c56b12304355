"""``python -m auvsym``: same as the ``auvsym`` command."""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
