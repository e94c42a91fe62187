"""``python -m pipelines.reconstruct``."""

import sys

from pipelines.reconstruct.cli import main

sys.exit(main())
