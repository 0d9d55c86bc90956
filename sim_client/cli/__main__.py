"""``python -m sim_client.cli``: the same as ``koopnav-sim``."""

import sys

from sim_client.cli import main

sys.exit(main())
