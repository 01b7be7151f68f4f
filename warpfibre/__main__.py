"""`python -m warpfibre ...` works like the `warpfibre` console script."""

import sys

from .apps.cli import main

sys.exit(main())
