"""``python -m foraging_swarm.robot SPEC ...``: one Python robot process of a fleet run."""

import sys

from foraging_swarm.robot import main

sys.exit(main())
