"""ROS parameter declarations made from the parameter table (:mod:`satphase.core.parameters`).

The table is the one place a parameter is defined; this module only turns its entries into
``ParameterDescriptor`` s, declares them on a node, refuses overrides (``-p``,
``--params-file``) of names the table does not give the node, and converts rclpy values back
to plain Python values.

The overrides a node was started with are read from ``Node._parameter_overrides``: rclpy 7.1
has no public accessor of them (rclcpp has ``get_parameter_overrides()``) and ignores an
override of a name never declared. Its public alternative,
``automatically_declare_parameters_from_overrides``, cannot declare an unset value (the
shipped ``angular_momentum: []`` stops the node with a ValueError), so it is not used.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                              ParameterException)
from rclpy.node import Node
from rclpy.parameter import Parameter

from satphase.core.parameters import (PREDICTOR_PARAMETERS, Layer, ParameterSpec, check_node_names,
                                      names_of)

__all__ = ['RECORDED_NAMES', 'declare_parameters', 'descriptor', 'recorded_parameters',
           'to_plain']

_ROS_TYPES = {'double': ParameterType.PARAMETER_DOUBLE,
              'integer': ParameterType.PARAMETER_INTEGER,
              'string': ParameterType.PARAMETER_STRING,
              'bool': ParameterType.PARAMETER_BOOL,
              'double_array': ParameterType.PARAMETER_DOUBLE_ARRAY}
_TYPE_HINTS = {'double': 'a floating-point number, e.g. 1.0 not 1',
               'integer': 'an integer', 'string': 'a string', 'bool': 'true or false',
               'double_array': 'a list of floating-point numbers, e.g. [0.0, 0.0, 1.0]'}
#: The node's parameters stored in a recording (the replay uses the estimator and pipeline
#: ones and keeps the rest as a record of the run).
RECORDED_NAMES = names_of('estimator', 'pipeline', 'node')


def descriptor(spec: ParameterSpec) -> ParameterDescriptor:
    """The ROS descriptor of a table entry (type, description, range, read-only)."""
    text = spec.description + (f' [{spec.unit}]' if spec.unit and spec.unit not in
                               spec.description else '')
    d = ParameterDescriptor(name=spec.name, type=_ROS_TYPES[spec.kind], description=text,
                            read_only=spec.read_only, additional_constraints=spec.constraints)
    if spec.low is not None and spec.high is not None:
        if spec.kind == 'double':
            d.floating_point_range = [FloatingPointRange(
                from_value=float(spec.low), to_value=float(spec.high), step=0.0)]
        elif spec.kind == 'integer':
            d.integer_range = [IntegerRange(from_value=int(spec.low), to_value=int(spec.high),
                                            step=1)]
    return d


def to_plain(name: str, value: Any) -> Any:
    """A plain Python value of an rclpy parameter value (unset/None arrays -> [])."""
    if value is None:
        return []
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        return value
    return [float(v) for v in value]


def declare_parameters(node: Node, table: Sequence[ParameterSpec] = PREDICTOR_PARAMETERS,
                       layers: Sequence[Layer] = ('estimator', 'pipeline', 'node')
                       ) -> dict[str, Any]:
    """Declare ``table``'s parameters of ``layers`` on ``node``; their plain values.

    An unset array default (``[]``) is declared as an unset DOUBLE_ARRAY (rcl cannot type an
    empty list). An override (``-p``, ``--params-file``) of any other name than these and
    rclpy's own is refused. Raises :class:`satphase.errors.ParameterError` naming the
    parameter (an unknown one with the closest valid name).
    """
    from satphase.errors import ParameterError

    overrides = node._parameter_overrides   # no public accessor (see the module's docstring)
    check_node_names(list(overrides), node.get_name(), table, layers)
    values: dict[str, Any] = {}
    for spec in table:
        if spec.layer not in layers:
            continue
        default: Any = spec.default
        if spec.kind == 'double_array' and not default:
            default = Parameter.Type.DOUBLE_ARRAY
        try:
            param = node.declare_parameter(spec.name, default, descriptor(spec))
        except InvalidParameterTypeException as err:
            raise ParameterError(spec.name,
                                 f'wrong type ({_TYPE_HINTS[spec.kind]}): {err}') from None
        except InvalidParameterValueException as err:
            raise ParameterError(spec.name, f'invalid value: {err}') from None
        except ParameterException as err:
            raise ParameterError(spec.name, str(err)) from None
        values[spec.name] = to_plain(spec.name, param.value) if spec.kind == 'double_array' \
            else param.value
    return values


def recorded_parameters(values: Mapping[str, Any]) -> dict[str, str]:
    """The ``satphase.parameters`` metadata record of a node's parameter values."""
    from satphase.io.metadata import parameters_metadata

    kept = {name: (list(value) if isinstance(value, tuple) else value)
            for name, value in values.items() if name in RECORDED_NAMES}
    return parameters_metadata(kept)
