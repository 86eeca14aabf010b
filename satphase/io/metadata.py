"""Placeholder until the io split lands (replaced by the io branch)."""
PARAMETERS_METADATA_NAME = 'satphase.parameters'
