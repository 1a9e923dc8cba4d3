"""`python -m mgpt` is the `mgpt` command."""

import sys

from mgpt.cli import main

sys.exit(main())
