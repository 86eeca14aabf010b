"""The parameters a bag stores: the ``satphase.parameters`` metadata record (YAML text).

No rclpy here: this module works without a ROS install.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Protocol

import yaml

from satphase.errors import BagError
from satphase.io.yaml_text import YAML_MAX_BYTES, YamlTextError, dump_yaml, load_yaml

__all__ = ['PARAMETERS_METADATA_NAME', 'bag_parameters', 'parameters_metadata']

#: Metadata record name under which a bag stores its parameters (``{'yaml': <text>}``).
PARAMETERS_METADATA_NAME = 'satphase.parameters'


class _HasMetadata(Protocol):
    """What :func:`bag_parameters` reads (a :class:`satphase.io.reader.BagReader`)."""

    @property
    def path(self) -> Path: ...

    @property
    def metadata(self) -> Mapping[str, Mapping[str, str]]: ...


def parameters_metadata(parameters: Mapping[str, Any]) -> dict[str, str]:
    """The ``satphase.parameters`` metadata record of a flat parameter dict."""
    plain = {k: (list(v) if isinstance(v, tuple) else v) for k, v in parameters.items()}
    try:
        text = dump_yaml(plain)
    except yaml.YAMLError as err:
        raise BagError(f'parameters cannot be stored as YAML: {err}') from err
    return {'yaml': text}


def bag_parameters(reader: _HasMetadata, *, max_bytes: int = YAML_MAX_BYTES
                   ) -> dict[str, Any] | None:
    """The flat parameter dict stored in a bag (``satphase.parameters``), or None.

    ``max_bytes``: the largest YAML text read (see :func:`satphase.io.yaml_text.load_yaml`).
    """
    record = reader.metadata.get(PARAMETERS_METADATA_NAME)
    if record is None or 'yaml' not in record:
        return None
    try:
        value = load_yaml(record['yaml'], f'{reader.path}: stored parameters',
                          max_bytes=max_bytes)
    except YamlTextError as err:
        raise BagError(str(err)) from err
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise BagError(f'{reader.path}: stored parameters are not a mapping')
    return value
