"""`python -m lab.cli`, the same as `twin`."""

import sys

from lab.cli import main

sys.exit(main())
