"""`python -m sim.cli`: the same as the `vtl` command."""

import sys

from sim.cli.commands import main

sys.exit(main())
