"""The ``satphase`` command: simulate, replay, recover, info, record, demo.

``simulate``/``replay``/``recover``/``info`` need no ROS install; ``record`` and ``demo``
load the rclpy nodes (:mod:`satphase.nodes.recorder`, :mod:`satphase.nodes.demo`) only when
used. Errors: a :class:`SatphaseError` prints ``error: <message>`` on stderr and exits 1;
Ctrl-C exits 130; bad command-line usage exits 2 (argparse).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from types import ModuleType
from typing import Any, Sequence

from satphase import __version__
from satphase.errors import SatphaseError

_NODE_COMMANDS = {
    'record': ('satphase.nodes.recorder',
               'record the live satphase topics to an MCAP bag (needs ROS 2 / rclpy)'),
    'demo': ('satphase.nodes.demo',
             'run the live demo: simulator + predictor, loop table on the terminal '
             '(needs ROS 2 / rclpy)'),
}


def _add_param_option(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument('-p', '--param', action='append', default=[], metavar='NAME:=VALUE',
                        help=f'{what} (value parsed as YAML, e.g. -p initial_attitude:=[0,0,0,1]);'
                             ' repeatable')


def _build_parser(load_node_command: str | None = None
                  ) -> tuple[argparse.ArgumentParser, ModuleType | None]:
    parser = argparse.ArgumentParser(
        prog='satphase',
        description='Attitude prediction and generalized Montgomery phase for self-deforming '
                    'spacecraft: simulate telemetry, replay bags offline, inspect and '
                    'recover bags, record or demo live.')
    parser.add_argument('--version', action='version', version=f'satphase {__version__}')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)

    p = sub.add_parser('simulate', help='write a simulated telemetry bag for a scenario',
                       description='Write a simulated telemetry bag (inertia, internal '
                                   'momentum, truth attitude) for a deformation scenario.')
    p.add_argument('scenario', help='scenario name (see satphase.core.scenarios)')
    p.add_argument('-o', '--output', required=True, help='output .mcap file')
    p.add_argument('--duration', type=float, default=120.0, help='seconds (default 120)')
    p.add_argument('--rate', type=float, default=20.0, help='telemetry rate, Hz (default 20)')
    p.add_argument('--compression', choices=('zstd', 'lz4', 'none'), default='zstd')
    _add_param_option(p, 'scenario setting override')
    p.add_argument('--overwrite', action='store_true', help='replace an existing output')

    p = sub.add_parser('replay', help='run the estimator offline over a telemetry bag',
                       description='Replay /satphase/inertia and /satphase/internal_momentum '
                                   'of a bag through the estimator; OUT = input topics + '
                                   'attitude, body momentum, angular velocity, loop phases.')
    p.add_argument('input', help='input bag (.mcap file, rosbag2 folder or .db3)')
    p.add_argument('-o', '--output', required=True, help='output .mcap file')
    p.add_argument('--params', metavar='FILE.yaml',
                   help='ROS 2 parameter file (attitude_predictor or /** section)')
    _add_param_option(p, 'parameter override')
    p.add_argument('--summary', metavar='FILE.json',
                   help='write a JSON summary (an existing file only with --overwrite; '
                        'never the input or OUT)')
    p.add_argument('--no-bag-parameters', action='store_true',
                   help="ignore the parameters stored in the input bag")
    p.add_argument('--overwrite', action='store_true', help='replace an existing output')

    p = sub.add_parser('recover', help='salvage a damaged bag into a clean, indexed one')
    p.add_argument('input', help='damaged bag')
    p.add_argument('-o', '--output', required=True, help='output .mcap file')
    p.add_argument('--overwrite', action='store_true', help='replace an existing output')

    p = sub.add_parser('info', help='topics, types, counts, parameters and damage of a bag')
    p.add_argument('input', help='bag (.mcap file, rosbag2 folder or .db3)')

    module = None
    for name, (module_name, help_text) in _NODE_COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == load_node_command:
            module = importlib.import_module(module_name)
            module.add_arguments(p)
    return parser, module


# ----------------------------------------------------------------------------- commands


def _cmd_simulate(args: argparse.Namespace) -> int:
    from satphase.io.parameter_file import parse_override
    from satphase.simulate import simulate_bag

    overrides = dict(parse_override(text) for text in args.param)
    result = simulate_bag(args.scenario, args.output, duration=args.duration, rate=args.rate,
                          overrides=overrides, compression=args.compression,
                          overwrite=args.overwrite)
    print(f'{result.output}: scenario {result.scenario}, {result.samples} samples at '
          f'{result.rate:g} Hz over {result.duration:g} s')
    return 0


def _format_replay(result: Any) -> str:
    lines = [f'replayed {result.input} -> {result.output}',
             f'  samples accepted: {result.samples}',
             f'  rejected: {result.rejected}'
             + (' (' + ', '.join(f'{k}: {v}' for k, v in sorted(result.rejections.items()))
                + ')' if result.rejections else '')]
    if result.resets:
        lines.append(f'  estimator resets on time jumps: {result.resets}')
    if result.replaced_topics:
        lines.append('  replaced input topics: ' + ', '.join(result.replaced_topics))
    from satphase.core.types import KIND_OPEN_ARC

    arcs = sum(1 for loop in result.loops if loop.kind == KIND_OPEN_ARC)
    lines.append(f'  loops: {len(result.loops) - arcs}' + (f', open arcs: {arcs}' if arcs else ''))
    if result.loops:
        lines.append(f"  {'loop':>4} {'end [s]':>10} {'theta_m':>13} {'integrated':>13} "
                     f"{'residual':>10}  {'kind':<8} regime")
        origin = result.loops[0].start_ns
        for loop in result.loops:
            lines.append(f'  {loop.index:>4} {(loop.end_ns - origin) * 1e-9:>10.3f} '
                         f'{loop.theta_m:>+13.9f} {loop.theta_integrated:>+13.9f} '
                         f'{loop.formula_residual:>10.2e}  {loop.kind:<8} {loop.regime}')
        for loop in result.loops:
            if loop.separatrix_crossing_ns is not None:
                lines.append(f'  {loop.kind.replace("_", " ")} {loop.index}: separatrix energy '
                             f'{loop.separatrix_energy:.9g} J crossed at '
                             f'{(loop.separatrix_crossing_ns - origin) * 1e-9:.3f} s')
    if result.damage:
        lines.append(f'  input damage: {result.damage}')
    return '\n'.join(lines)


def _cmd_replay(args: argparse.Namespace) -> int:
    from satphase.io.parameter_file import resolve_parameters
    from satphase.replay import replay_bag

    parameters = resolve_parameters(None, args.params, args.param)
    result = replay_bag(args.input, args.output, parameters, overwrite=args.overwrite,
                        use_bag_parameters=not args.no_bag_parameters,
                        summary_path=args.summary or None)
    print(_format_replay(result))
    return 0


def _cmd_recover(args: argparse.Namespace) -> int:
    from satphase.io.recover import recover_bag

    report = recover_bag(args.input, args.output, overwrite=args.overwrite)
    print(f'{args.output}: saved {report.messages_saved} messages from {args.input}')
    print(f'damage: {report.damage}' if report.damage else 'damage: none found')
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    from satphase.io.metadata import bag_parameters
    from satphase.io.reader import open_bag

    reader = open_bag(args.input)
    # Every message is read: that is what checks the CRCs and the summary against the data.
    counts: dict[str, int] = {}
    start = end = None
    for info, log_time, _pub, _seq, _data in reader.raw_messages():
        counts[info.topic] = counts.get(info.topic, 0) + 1
        if start is None:
            start = log_time
        end = log_time
    print(f'bag:      {reader.path}')
    if len(reader.files) > 1 or reader.files[0] != reader.path:
        print('files:    ' + ', '.join(str(f) for f in reader.files))
    print(f'profile:  {reader.profile or "(none)"}   library: {reader.library or "(none)"}')
    if start is not None and end is not None:
        print(f'time:     {start} .. {end} ns ({(end - start) * 1e-9:.3f} s)')
    total = sum(counts.values())
    print(f'messages: {total}')
    topics = reader.topics
    width = max((len(t) for t in topics), default=5)
    print('topics:')
    for topic, type_name in sorted(topics.items()):
        print(f'  {topic:<{width}}  {type_name}  {counts.get(topic, 0)}')
    params = bag_parameters(reader)
    if params is not None:
        print('parameters:')
        for name, value in sorted(params.items()):
            print(f'  {name}: {value!r}')
    other = sorted(n for n in reader.metadata if n != 'satphase.parameters')
    if other:
        print('metadata: ' + ', '.join(other))
    for file, integrity in reader.integrity:
        where = f' ({file.name})' if len(reader.files) > 1 else ''
        print(f'checked:  {integrity}{where}')
    print(f'damage:   {reader.damage}' if reader.damage else 'damage:   none')
    return 0


_COMMANDS = {'simulate': _cmd_simulate, 'replay': _cmd_replay, 'recover': _cmd_recover,
             'info': _cmd_info}


def _one_line(message: str) -> str:
    """``message`` with its line breaks escaped: an error is one line, whatever a file name
    or a quoted value holds."""
    return message.replace('\r', '\\r').replace('\n', '\\n')


def _requested_node_command(argv: Sequence[str]) -> str | None:
    for arg in argv:
        if arg.startswith('-'):
            continue
        return arg if arg in _NODE_COMMANDS else None
    return None


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``satphase`` console script; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    node_command = _requested_node_command(argv)
    try:
        try:
            parser, module = _build_parser(node_command)
        except ImportError as err:
            assert node_command is not None
            print(f"error: 'satphase {node_command}' needs the ROS 2 nodes "
                  f'({_NODE_COMMANDS[node_command][0]}), which cannot be loaded: {err}',
                  file=sys.stderr)
            return 1
        args = parser.parse_args(argv)
        if module is not None:
            return int(module.run(args) or 0)
        return _COMMANDS[args.command](args)
    except SatphaseError as err:
        print(f'error: {_one_line(str(err))}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print('interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
