"""`python -m league.cli`: the `hcsp` command line, as the installed `hcsp` runs it."""

import sys

from league.cli import main

sys.exit(main())
