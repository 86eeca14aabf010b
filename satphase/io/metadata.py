"""Placeholder until the io split lands (replaced by the io branch)."""
from satphase.parameters import PARAMETERS_METADATA_NAME  # noqa: F401
