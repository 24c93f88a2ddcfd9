"""``python -m swarmcast.cli``."""

import sys

from swarmcast.cli.main import main

sys.exit(main())
