"""The product tests' fixtures, for the study tests."""

from tests.conftest import rng  # noqa: F401
