"""One-off studies: how a default was chosen, or a question about the data. Each writes its report to
``research/reports/`` and names its own command; none is part of the product or of ``make results``."""
