"""`python -m console` runs the `fieldwatch` command line."""

import sys

from console.cli import main

sys.exit(main())
