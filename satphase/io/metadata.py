"""The parameters a bag stores: the ``satphase.parameters`` metadata record (YAML text).

No rclpy here: this module works without a ROS install.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Protocol

import yaml

from satphase.errors import BagError
from satphase.io.limits import DEFAULT_LIMITS, ReadLimits
from satphase.io.yaml_text import YamlTextError, dump_yaml, load_yaml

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


def bag_parameters(reader: _HasMetadata, *, limits: ReadLimits = DEFAULT_LIMITS
                   ) -> dict[str, Any] | None:
    """The flat parameter dict stored in a bag (``satphase.parameters``), or None.

    ``limits``: ``max_yaml_size`` and ``max_yaml_aliases`` bound the YAML text read.
    """
    record = reader.metadata.get(PARAMETERS_METADATA_NAME)
    if record is None or 'yaml' not in record:
        return None
    try:
        value = load_yaml(record['yaml'], f'{reader.path}: stored parameters',
                          max_bytes=limits.max_yaml_size,
                          max_aliases=limits.max_yaml_aliases)
    except YamlTextError as err:
        raise BagError(str(err)) from err
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise BagError(f'{reader.path}: stored parameters are not a mapping')
    return value
