"""``python -m sonar_proposals.runtime.service``: run sonar-proposald."""

import sys

from .main import main

sys.exit(main())
