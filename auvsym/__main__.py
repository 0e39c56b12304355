"""``python -m auvsym``: same as the ``auvsym`` command."""

import sys

from .cli import main

sys.exit(main())
