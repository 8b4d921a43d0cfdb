"""``python -m thor ...`` is the ``thor`` command line (for environments without the script on PATH)."""

import sys

from thor.cli import main

sys.exit(main())
