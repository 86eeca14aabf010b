"""The ``satphase`` command: simulate, replay, batch, recover, report, info, record, demo.

``simulate``, ``replay``, ``batch``, ``recover``, ``report`` and ``info`` need no ROS install;
``record`` and ``demo`` load the rclpy nodes (:mod:`satphase.nodes.recorder`,
:mod:`satphase.nodes.demo`) only when used, ``batch`` loads dask (:mod:`satphase.batch_dask`)
only when used. Errors: a :class:`SatphaseError` prints ``error: <message>`` on stderr and
exits 1; Ctrl-C exits 130; bad command-line usage exits 2 (argparse, or a
:class:`UsageError`). ``batch`` exits 1 when any bag failed. The long commands draw a
progress bar on stderr when it is a terminal (:mod:`satphase.progress`; ``--quiet``: none).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from types import ModuleType
from typing import Any, Sequence

from satphase import __version__
from satphase.errors import SatphaseError, UsageError
from satphase.progress import terminal_progress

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


def _add_parameter_options(parser: argparse.ArgumentParser, *, purpose: str = '',
                           bag_parameters: bool = True) -> None:
    """--params, -p and (``bag_parameters``) --no-bag-parameters; ``purpose``: what the
    parameters are for, appended to their help."""
    parser.add_argument('--params', metavar='FILE.yaml',
                        help=f'ROS 2 parameter file (attitude_predictor or /** section){purpose}')
    _add_param_option(parser, f'parameter override{purpose}')
    if bag_parameters:
        parser.add_argument('--no-bag-parameters', action='store_true',
                            help='ignore the parameters stored in the input bag')


def _size(text: str) -> int:
    from satphase.io.limits import parse_size

    try:
        return parse_size(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _add_limit_options(parser: argparse.ArgumentParser) -> None:
    """The read limits (:class:`satphase.io.limits.ReadLimits`), each an option."""
    from satphase.io.limits import DEFAULT_LIMITS, LIMIT_OPTIONS

    group = parser.add_argument_group('read limits (raise them for an unusual but trusted bag)')
    for name, (what, in_bytes) in LIMIT_OPTIONS.items():
        default = getattr(DEFAULT_LIMITS, name)
        group.add_argument('--' + name.replace('_', '-'), dest=name, metavar='N',
                           type=_size if in_bytes else int, default=default,
                           help=f'{what} (default {default})')


def _limits(args: argparse.Namespace) -> Any:
    from satphase.io.limits import LIMIT_OPTIONS, ReadLimits

    return ReadLimits(**{name: getattr(args, name) for name in LIMIT_OPTIONS})


class _VersionAction(argparse.Action):
    """``--version``: the version and the kernel the default 'auto' runs (imported only
    when asked: the kernel module loads the integrator)."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: Any, option_string: str | None = None) -> None:
        from satphase.core.kernel import active_kernel, compiled_unavailable
        why = compiled_unavailable()
        note = '' if why is None else f' ({why})'
        print(f'satphase {__version__}\nkernel: {active_kernel()}{note}')
        parser.exit()


def _add_quiet_option(parser: argparse.ArgumentParser, prints: bool = False) -> None:
    parser.add_argument('-q', '--quiet', action='store_true',
                        help='print nothing but errors: no summary, no progress bar'
                        if prints else
                        'no progress bar (it is drawn only when stderr is a terminal)')


class _ScenarioHelpAction(argparse.Action):
    """``simulate --help``: the help and the scenario table (imported only when asked: the
    scenarios load scipy)."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: Any, option_string: str | None = None) -> None:
        parser.print_help()
        print('\n' + _scenario_help())
        parser.exit()


def _scenario_help() -> str:
    """The scenarios, each with its default duration, description and settings (defaults),
    then the measured-attitude settings: from the scenario and parameter tables."""
    import textwrap

    from satphase.core.parameters import MEASURED_SIMULATION_NAMES, SIMULATOR_PARAMETERS
    from satphase.core.scenarios import SCENARIO_NAMES, scenario_class, scenario_settings

    def settings_lines(settings: dict[str, Any]) -> list[str]:
        lines = ['     ']
        for name, value in settings.items():
            text = f'{name}={value}'.replace(', ', ',')
            if len(lines[-1]) + 2 + len(text) > 96 and lines[-1].strip():
                lines.append('     ')
            lines[-1] += '  ' + text
        return lines

    lines = ["scenarios (-p NAME:=VALUE sets a setting; --duration defaults to the scenario's):"]
    for name in SCENARIO_NAMES:
        cls = scenario_class(name)
        lines += textwrap.wrap(f'{name} ({cls.default_duration:g} s by default): '
                               f'{cls.description}', 98, initial_indent='  ',
                               subsequent_indent='       ')
        lines += settings_lines(scenario_settings(name))
    measured = {spec.name: spec.default for spec in SIMULATOR_PARAMETERS
                if spec.name in MEASURED_SIMULATION_NAMES}
    lines.append('measured attitude, any scenario (-p; off at rate 0):')
    lines += settings_lines(measured)
    return '\n'.join(lines)


def _build_parser(load_node_command: str | None = None
                  ) -> tuple[argparse.ArgumentParser, ModuleType | None]:
    parser = argparse.ArgumentParser(
        prog='satphase',
        description='Attitude prediction and generalized Montgomery phase for self-deforming '
                    'spacecraft: simulate telemetry, replay bags offline, inspect and '
                    'recover bags, record or demo live.')
    parser.add_argument('--version', action=_VersionAction, nargs=0,
                        help="show the version and the step kernel ('compiled' or 'python') "
                             'and exit')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)

    p = sub.add_parser('simulate', help='write a simulated telemetry bag for a scenario',
                       description='Write a simulated telemetry bag (inertia, internal '
                                   'momentum, truth attitude) for a deformation scenario.',
                       add_help=False)
    p.add_argument('-h', '--help', action=_ScenarioHelpAction, nargs=0,
                   help='show this help, with the scenarios and their settings, and exit')
    p.add_argument('scenario', help='scenario name (listed below)')
    p.add_argument('-o', '--output', required=True, help='output .mcap file')
    p.add_argument('--duration', type=float, default=None,
                   help="seconds (default or 0: the scenario's, listed below: two loops or more)")
    p.add_argument('--rate', type=float, default=20.0, help='telemetry rate, Hz (default 20)')
    p.add_argument('--compression', choices=('zstd', 'lz4', 'none'), default='zstd')
    p.add_argument('--no-truth', dest='truth', action='store_false',
                   help='leave out /satphase/truth/attitude (its integration takes most of '
                        'the time: for long runs at scale)')
    _add_param_option(p, 'scenario setting override')
    p.add_argument('--overwrite', action='store_true', help='replace an existing output')
    _add_quiet_option(p)

    p = sub.add_parser('replay', help='run the estimator offline over a telemetry bag',
                       description='Replay /satphase/inertia and /satphase/internal_momentum '
                                   'of a bag through the estimator; OUT = input topics + '
                                   'attitude, body momentum, angular velocity, loop phases.')
    p.add_argument('input', help='input bag (.mcap file, rosbag2 folder or .db3)')
    p.add_argument('-o', '--output', required=True, help='output .mcap file')
    _add_parameter_options(p)
    p.add_argument('--summary', metavar='FILE.json',
                   help='write a JSON summary (an existing file only with --overwrite; '
                        'never the input or OUT)')
    p.add_argument('--loops', action='store_true',
                   help=f'print every loop (default: the first and last {SUMMARY_LOOPS})')
    p.add_argument('--overwrite', action='store_true', help='replace an existing output')
    _add_limit_options(p)
    _add_quiet_option(p, prints=True)

    p = sub.add_parser('batch', help='replay many bags in parallel on Dask (local or a cluster)',
                       description='Replay every input bag as satphase replay does, in '
                                   'parallel on Dask distributed: OUTDIR/NAME.mcap and '
                                   'OUTDIR/NAME.summary.json per bag, and the fleet tables '
                                   'OUTDIR/loops.csv and OUTDIR/bags.csv. Exit 0 when every '
                                   'bag succeeded, 1 when any failed, 2 for a usage error.')
    p.add_argument('inputs', nargs='+', metavar='INPUT',
                   help='bag (.mcap, .db3), rosbag2 folder, or directory searched for them')
    p.add_argument('-o', '--output', required=True, metavar='OUTDIR',
                   help='output directory (created if needed)')
    _add_parameter_options(p, bag_parameters=False)
    p.add_argument('--workers', type=int, metavar='N',
                   help='local worker processes, one thread each (default: the number of '
                        'cores)')
    p.add_argument('--scheduler', metavar='ADDRESS',
                   help='run on the existing Dask cluster at ADDRESS (tcp://host:port); its '
                        'workers must see the same paths (shared storage)')
    p.add_argument('--force', action='store_true',
                   help='replay every bag, even those whose outputs are up to date, and '
                        'replace outputs no batch made')
    _add_limit_options(p)

    p = sub.add_parser('recover', help='salvage a damaged bag into a clean, indexed one',
                       description='Copy every readable message of a damaged bag (truncated, '
                                   'bad CRCs, a lost summary) into a clean, indexed MCAP '
                                   'file, and say what was damaged.')
    p.add_argument('input', help='damaged bag')
    p.add_argument('-o', '--output', required=True, help='output .mcap file')
    p.add_argument('--overwrite', action='store_true', help='replace an existing output')
    _add_limit_options(p)
    _add_quiet_option(p)

    p = sub.add_parser('report', help='an HTML report of a run: header, figures, loop table',
                       description='Write one self-contained HTML report (figures embedded, '
                                   'nothing fetched) of a bag: its recorded outputs, or, for '
                                   'a telemetry-only bag (or with --replay, --params or -p), '
                                   'a replay made in memory first.')
    p.add_argument('input', help='bag (.mcap file, rosbag2 folder or .db3)')
    p.add_argument('-o', '--output', required=True, metavar='REPORT.html',
                   help='output HTML file')
    p.add_argument('--png', metavar='DIR', help='also write each figure to DIR/NAME.png')
    p.add_argument('--replay', action='store_true',
                   help='replay the telemetry even when the bag holds recorded outputs')
    _add_parameter_options(p, purpose=' for the replay (implies --replay)')
    p.add_argument('--overwrite', action='store_true', help='replace existing outputs')
    _add_quiet_option(p)
    _add_limit_options(p)

    p = sub.add_parser('info', help='topics, types, counts, parameters and damage of a bag',
                       description='Read a whole bag (checking its CRCs and summary against '
                                   'the data) and print its time span (UTC), topics, types, '
                                   'message counts, stored parameters and damage.')
    p.add_argument('input', help='bag (.mcap file, rosbag2 folder or .db3)')
    _add_limit_options(p)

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
    with terminal_progress('simulate', quiet=args.quiet) as progress:
        result = simulate_bag(args.scenario, args.output, duration=args.duration,
                              rate=args.rate, overrides=overrides,
                              compression=args.compression, overwrite=args.overwrite,
                              progress=progress, truth=args.truth)
    print(f'{result.output}: scenario {result.scenario}, {result.samples} samples at '
          f'{result.rate:g} Hz over {result.duration:g} s')
    return 0


#: Loops the replay's terminal summary shows at each end of the table (``--loops``: all).
SUMMARY_LOOPS = 5
#: Loops named per warning kind on the terminal at most.
_NAMED_LOOPS = 10


def _loop_row(loop: Any, origin: int, kinds: Sequence[str], checked: bool) -> str:
    check = ''
    if checked:
        check = (f'{"n/a":>10} ' if loop.phase_residual is None else
                 f'{loop.phase_residual:>+10.2e} ')
    return (f'  {loop.index:>4} {(loop.end_ns - origin) * 1e-9:>10.3f} '
            f'{loop.theta_m:>+13.9f} {loop.theta_integrated:>+13.9f} '
            f'{loop.formula_residual:>10.2e} {loop.closure_gap:>9.2e} {check} '
            f'{loop.kind:<8} {loop.regime:<18} ' + ','.join(kinds)).rstrip()


def _named(indices: Sequence[int]) -> str:
    shown = ', '.join(str(i) for i in indices[:_NAMED_LOOPS])
    return shown + (f', ... ({len(indices)} in all)' if len(indices) > _NAMED_LOOPS else '')


def _format_replay(result: Any, all_loops: bool = False) -> str:
    """The replay's terminal summary: counts, warnings, and the first and last
    :data:`SUMMARY_LOOPS` loops (every loop with ``all_loops``)."""
    from satphase.core.report import WARNING_TEXT, loop_warning_kinds, warnings_line
    from satphase.core.types import KIND_OPEN_ARC

    lines = [f'replayed {result.input} -> {result.output}',
             f'  samples accepted: {result.samples}',
             f'  rejected: {result.rejected}'
             + (' (' + ', '.join(f'{k}: {v}' for k, v in sorted(result.rejections.items()))
                + ')' if result.rejections else '')]
    if result.resets:
        lines.append(f'  estimator resets on time jumps: {result.resets}')
    if result.replaced_topics:
        lines.append('  replaced input topics: ' + ', '.join(result.replaced_topics))
    lines.append(f'  kernel: {result.kernel}, integrator: {result.parameters.get("integrator")}')
    arcs = sum(1 for loop in result.loops if loop.kind == KIND_OPEN_ARC)
    lines.append(f'  loops: {len(result.loops) - arcs}' + (f', open arcs: {arcs}' if arcs else ''))
    measured = result.measured
    if measured:
        lines.append(f"  measured attitude: {measured['accepted']} accepted, "
                     f"{measured['rejected']} rejected"
                     + (' (' + ', '.join(f'{k}: {v}' for k, v in measured['rejections'].items())
                        + ')' if measured['rejections'] else '')
                     + f"; largest residual {measured['max_residual']:.3e} rad")
        lines.append(f"  loop checks: {measured['loops_checked']} checked, "
                     f"{measured['loops_unchecked']} unchecked")
    if result.damage:
        lines.append(f'  input damage: {result.damage}')
    kinds_of = {id(loop): loop_warning_kinds(loop, result.thresholds) for loop in result.loops}
    total = sum(result.warnings.values())
    lines.append(f'  warnings: {total}'
                 + (f' ({warnings_line(result.warnings)})' if total else ''))
    for kind, count in result.warnings.items():
        if count:
            loops = [loop.index for loop in result.loops if kind in kinds_of[id(loop)]]
            lines.append(f'    WARN {kind}: {count} {WARNING_TEXT[kind]}'
                         + (f'; loops {_named(loops)}' if loops else ''))
    if result.loops:
        checked = any(loop.phase_residual is not None for loop in result.loops)
        lines.append(f"  {'loop':>4} {'end [s]':>10} {'theta_m':>13} {'integrated':>13} "
                     f"{'residual':>10} {'gap':>9} "
                     + (f"{'phase res.':>10} " if checked else '')
                     + f" {'kind':<8} {'regime':<18} warnings")
        origin = result.loops[0].start_ns
        shown = list(result.loops)
        left_out = 0
        if not all_loops and len(shown) > 2 * SUMMARY_LOOPS:
            left_out = len(shown) - 2 * SUMMARY_LOOPS
            shown = shown[:SUMMARY_LOOPS] + shown[-SUMMARY_LOOPS:]
        for k, loop in enumerate(shown):
            if left_out and k == SUMMARY_LOOPS:
                lines.append(f'  ... {left_out} loops left out (--loops prints them all; '
                             '--summary FILE.json has every field of every loop)')
            lines.append(_loop_row(loop, origin, kinds_of[id(loop)], checked))
        for loop in shown:
            if loop.separatrix_crossing_ns is not None:
                lines.append(f'  {loop.kind.replace("_", " ")} {loop.index}: separatrix energy '
                             f'{loop.separatrix_energy:.9g} J crossed at '
                             f'{(loop.separatrix_crossing_ns - origin) * 1e-9:.3f} s')
    return '\n'.join(lines)


def _folder_notice(path: str) -> str | None:
    """Refuse a folder of several bags (UsageError) before any work; the notice to print
    (once the bag is read) when a folder that is no rosbag2 bag is read as the one bag in
    it."""
    from satphase.io.reader import folder_notice

    return folder_notice(path)


def _print_notice(notice: str | None, quiet: bool = False) -> None:
    if notice is not None and not quiet:
        print(notice, file=sys.stderr)


def _cmd_replay(args: argparse.Namespace) -> int:
    from satphase.io.parameter_file import command_parameters
    from satphase.replay import replay_bag

    limits = _limits(args)
    parameters = command_parameters(args.params, args.param, limits=limits)
    notice = _folder_notice(args.input)
    with terminal_progress('', quiet=args.quiet) as progress:
        result = replay_bag(args.input, args.output, parameters, overwrite=args.overwrite,
                            use_bag_parameters=not args.no_bag_parameters,
                            summary_path=args.summary or None, limits=limits,
                            progress=progress)
    _print_notice(notice, args.quiet)
    if not args.quiet:
        print(_format_replay(result, all_loops=args.loops))
    return 0


def _batch_progress(progress: Any) -> None:
    """One self-overwriting line on the terminal (stderr)."""
    sys.stderr.write(f'\r\x1b[K{progress.done}/{progress.total} bags, '
                     f'{progress.samples_per_s:,.0f} samples/s, {progress.failed} failed')
    sys.stderr.flush()


def _cmd_batch(args: argparse.Namespace) -> int:
    from satphase.batch import discover_inputs, plan_jobs, run_batch
    from satphase.io.parameter_file import command_parameters

    limits = _limits(args)
    # Every option is checked here, before a cluster starts or any file is touched.
    parameters = command_parameters(args.params, args.param, limits=limits)
    jobs = plan_jobs(discover_inputs(args.inputs, args.output), args.output, parameters,
                     force=args.force, limits=limits)
    from satphase.batch_dask import DaskExecutor

    execute = DaskExecutor(workers=args.workers, scheduler=args.scheduler)
    on_terminal = sys.stderr.isatty()
    try:
        outcome = run_batch(jobs, args.output, execute,
                            on_progress=_batch_progress if on_terminal else None)
    finally:
        if on_terminal:
            sys.stderr.write('\n')
    for record in outcome.failed:
        print(f'failed: {record.name} ({record.input}): {record.error}', file=sys.stderr)
    samples = sum(r.samples for r in outcome.records if r.status == 'ok')
    warned = [r for r in outcome.records if any(r.warnings.values())]
    print(f'{len(outcome.records)} bags: {outcome.count("ok")} replayed, '
          f'{outcome.count("skipped")} up to date, {len(outcome.failed)} failed; '
          f'{samples} samples in {outcome.elapsed_s:.1f} s')
    if warned:
        print(f'warnings: {sum(sum(r.warnings.values()) for r in warned)} in {len(warned)} '
              f'bag(s) (by kind in {outcome.bags_table})')
    print(f'tables: {outcome.loops_table}, {outcome.bags_table}'
          + ('' if outcome.tables_written else
             ' (kept as they were: no bag replayed, and the failures are not written over '
             'earlier results)'))
    return 1 if outcome.failed else 0


def _cmd_recover(args: argparse.Namespace) -> int:
    from satphase.io.recover import recover_bag

    with terminal_progress('', quiet=args.quiet) as progress:
        report = recover_bag(args.input, args.output, overwrite=args.overwrite,
                             limits=_limits(args), progress=progress)
    print(f'{args.output}: saved {report.messages_saved} messages from {args.input}')
    print(f'damage: {report.damage}' if report.damage else 'damage: none found')
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from satphase.core.report import warnings_line
    from satphase.html_report import write_report
    from satphase.io.parameter_file import command_parameters

    limits = _limits(args)
    parameters = (command_parameters(args.params, args.param, limits=limits)
                  if args.params or args.param else None)
    notice = _folder_notice(args.input)
    with terminal_progress('report', quiet=args.quiet) as progress:
        result = write_report(args.input, args.output, parameters,
                              replay=args.replay or parameters is not None,
                              use_bag_parameters=not args.no_bag_parameters,
                              png_dir=args.png, overwrite=args.overwrite, progress=progress,
                              limits=limits)
    _print_notice(notice, args.quiet)
    if args.quiet:
        return 0
    source = ('a replay (in memory) of' if result.replayed else 'the recorded outputs of')
    print(f'{result.output}: {len(result.figures)} figures ({", ".join(result.figures)}), '
          f'{result.loops} loop(s), from {source} {args.input}')
    print(f'warnings: {sum(result.warnings.values())}'
          + (f' ({warnings_line(result.warnings)})' if any(result.warnings.values()) else ''))
    for path in result.pngs:
        print(f'  {path}')
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    from satphase.core.report import utc_text
    from satphase.io.metadata import bag_parameters
    from satphase.io.reader import open_bag

    notice = _folder_notice(args.input)
    reader = open_bag(args.input, limits=_limits(args))
    _print_notice(notice)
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
        print(f'time:     {utc_text(start)} .. {utc_text(end)} ({(end - start) * 1e-9:.3f} s; '
              f'log times {start} .. {end} ns)')
    total = sum(counts.values())
    print(f'messages: {total}')
    topics = reader.topics
    width = max((len(t) for t in topics), default=5)
    print('topics:')
    for topic, type_name in sorted(topics.items()):
        print(f'  {topic:<{width}}  {type_name}  {counts.get(topic, 0)}')
    params = bag_parameters(reader, limits=reader.limits)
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


_COMMANDS = {'simulate': _cmd_simulate, 'replay': _cmd_replay, 'batch': _cmd_batch,
             'recover': _cmd_recover, 'report': _cmd_report, 'info': _cmd_info}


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
    except UsageError as err:
        print(f'error: {_one_line(str(err))}', file=sys.stderr)
        return 2
    except SatphaseError as err:
        print(f'error: {_one_line(str(err))}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print('interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
