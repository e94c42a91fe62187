"""``python -m pipelines.denoise``."""

import sys

from pipelines.denoise.cli import main

sys.exit(main())
