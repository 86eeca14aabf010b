"""Parameters from text: ROS 2 parameter files and ``name:=value`` overrides.

The values are parsed here (:func:`satphase.io.yaml_text.load_yaml`: safe, bounded, YAML 1.2
floats such as ``1e-9`` as rcl reads them); they are checked against the parameter table by
:func:`satphase.core.config.validate_parameters`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from satphase.core.config import merge_parameters
from satphase.core.parameters import NODE_NAME, check_names, check_override_names, predictor_spec
from satphase.errors import ParameterError, ParameterFileError
from satphase.io.limits import DEFAULT_LIMITS, ReadLimits
from satphase.io.yaml_text import YamlTextError, load_yaml, read_yaml_file

__all__ = ['command_parameters', 'load_parameter_file', 'parse_override', 'resolve_parameters']


def parse_override(text: str) -> tuple[str, Any]:
    """``name:=value`` -> (name, value); the value is parsed as YAML (``[0,0,1]``, ``1e-9``)."""
    name, sep, raw = text.partition(':=')
    name = name.strip()
    if not sep or not name:
        raise ParameterError(text, "expected name:=value (e.g. -p initial_attitude:=[0,0,0,1])")
    try:
        value = load_yaml(raw, 'value') if raw.strip() else ''
    except YamlTextError as err:
        raise ParameterError(name, err.reason) from err
    return name, value


def _flatten(prefix: str, mapping: Mapping[str, Any], out: dict[str, Any]) -> None:
    for key, value in mapping.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            _flatten(name + '.', value, out)
        else:
            out[name] = value


def _node_sections(tree: Any, path: tuple[str, ...],
                   found: list[tuple[tuple[str, ...], dict[str, Any]]]) -> None:
    if not isinstance(tree, dict):
        return
    for key, value in tree.items():
        if key == 'ros__parameters':
            if isinstance(value, dict):
                found.append((path, value))
            continue
        parts = path + tuple(p for p in str(key).split('/') if p)
        _node_sections(value, parts, found)


def _matches(parts: tuple[str, ...], node_name: str, namespace: str) -> str | None:
    """'wildcard', 'own' or None: how a section's key path applies to the node (rcl's rules:
    ``*`` is one name token, ``**`` any number)."""
    if not parts:
        return None
    *ns_parts, last = parts
    ns = [p for p in namespace.split('/') if p]
    if last == '**' and (ns_parts in ([], ['**']) or ns_parts == ns[:len(ns_parts)]):
        return 'wildcard'
    if last == '*' and ns_parts == ns:
        return 'wildcard'
    if last == node_name and (ns_parts == ns or ns_parts == ['**']):
        return 'own'
    return None


def load_parameter_file(path: str | os.PathLike[str], node_name: str = NODE_NAME,
                        namespace: str = '/', *, limits: ReadLimits = DEFAULT_LIMITS
                        ) -> dict[str, Any]:
    """Flat parameters for the node ``namespace``/``node_name`` from a ROS 2 parameter file.

    As rcl resolves them: sections ``/**`` and ``node_name`` (``/node_name``) apply to a
    node in the root namespace; ``/ns/node_name`` (or nested ``ns: node_name:``) to the
    node in ``/ns``; ``/**/node_name`` in any namespace. Wildcard sections first, then the
    node's own, each in file order. Nested parameter mappings become dotted names.
    ``limits``: ``max_yaml_size`` and ``max_yaml_aliases`` bound the file read.
    """
    p = Path(path)
    try:
        tree = read_yaml_file(p, max_bytes=limits.max_yaml_size,
                              max_aliases=limits.max_yaml_aliases)
    except FileNotFoundError as err:
        raise ParameterFileError(str(p), 'no such file') from err
    except OSError as err:
        raise ParameterFileError(str(p), f'cannot read it: {err.strerror or err}') \
            from err
    except YamlTextError as err:
        raise ParameterFileError(str(p), err.reason) from err
    sections: list[tuple[tuple[str, ...], dict[str, Any]]] = []
    _node_sections(tree, (), sections)
    if not sections:
        raise ParameterFileError(str(p), "no 'ros__parameters' section (expected "
                                 f"'{node_name}: ros__parameters: {{...}}' or '/**: ...')")
    wildcard, own = [], []
    for parts, params in sections:
        match = _matches(parts, node_name, namespace)
        if match == 'wildcard':
            wildcard.append(params)
        elif match == 'own':
            own.append(params)
    if not wildcard and not own:
        raise ParameterFileError(str(p), f"no 'ros__parameters' section for node "
                                 f"'{node_name}' or '/**'")
    out: dict[str, Any] = {}
    for params in wildcard + own:
        _flatten('', params, out)
    return out


def resolve_parameters(bag_params: Mapping[str, Any] | None = None,
                       params_file: str | os.PathLike[str] | None = None,
                       overrides: Sequence[str] | Mapping[str, Any] | None = None, *,
                       limits: ReadLimits = DEFAULT_LIMITS) -> dict[str, Any]:
    """The merged flat parameters: bag's, then the file's, then ``overrides``.

    ``overrides``: ``['name:=value', ...]`` or an already parsed mapping. Not validated here
    (see :func:`satphase.core.config.validate_parameters`).
    """
    file_params = load_parameter_file(params_file, limits=limits) \
        if params_file is not None else None
    if overrides is None:
        parsed: dict[str, Any] = {}
    elif isinstance(overrides, Mapping):
        parsed = dict(overrides)
    else:
        parsed = dict(parse_override(text) for text in overrides)
    return merge_parameters(bag_params, file_params, parsed)


def command_parameters(params_file: str | os.PathLike[str] | None, overrides: Sequence[str],
                       *, limits: ReadLimits = DEFAULT_LIMITS) -> dict[str, Any]:
    """The parameters of ``satphase replay``, ``batch`` or ``report``: the file's, then the
    ``-p`` overrides, checked before any work. A ``-p`` name outside the estimator and
    pipeline layers is a :class:`~satphase.errors.UsageError`
    (:func:`satphase.core.parameters.check_override_names`); an unknown name in the file,
    or any value out of its kind or range, a :class:`ParameterError`. (Cross-field checks
    wait for the bag's own parameters.)"""
    parsed = dict(parse_override(text) for text in overrides)
    check_override_names(list(parsed))
    merged = resolve_parameters(None, params_file, parsed, limits=limits)
    check_names(merged)
    for name, value in merged.items():
        predictor_spec(name).check(value)
    return merged
