"""Fleet replay, the engine-independent half: inputs, output names, the per-bag job, the
up-to-date check and the fleet tables (no dask here: :mod:`satphase.batch_dask` runs the jobs).

Each input bag ``NAME`` gets, in OUTDIR:

* ``NAME.mcap`` and ``NAME.summary.json``: exactly what ``satphase replay IN -o
  OUTDIR/NAME.mcap --summary OUTDIR/NAME.summary.json`` writes (the job calls
  :func:`satphase.replay.replay_bag`; the summary records both paths as spelled);
* ``NAME.batch.json``: the batch's own record (the fingerprint of the parameters and of the
  satphase code, the input files' sizes and times, the outputs' sizes and times, the wall
  time), by which a re-run knows the outputs are complete and up to date.

and the batch writes ``loops.csv`` (one row per loop of every bag, read back from the
summaries) and ``bags.csv`` (one row per bag). Every file is written under a temporary name
and renamed when complete (:class:`~satphase.io.writer.AtomicFile`).

Imports satphase.core, satphase.io and satphase.replay only.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import stat
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from functools import lru_cache
from pathlib import Path
from typing import Any, Final

from satphase import __version__
from satphase.core.report import LOOP_FIELD_UNITS, WARNING_KINDS, warning_counts
from satphase.core.types import REJECTION_REASONS, LoopEvent
from satphase.errors import SatphaseError, UsageError
from satphase.io.limits import DEFAULT_LIMITS, ReadLimits
from satphase.io.reader import BAG_FILE_SUFFIXES
from satphase.io.writer import AtomicFile, partial_paths
from satphase.replay import replay_bag

__all__ = ['BAGS_TABLE', 'LOOPS_TABLE', 'BagJob', 'BagRecord', 'BatchOutcome', 'Progress',
           'discover_inputs', 'is_up_to_date', 'parameters_fingerprint', 'plan_jobs',
           'run_batch', 'run_job', 'run_sequential', 'write_tables']

#: File suffixes of a bag given as one file (a rosbag2 folder is found by its metadata.yaml).
BAG_SUFFIXES: Final = BAG_FILE_SUFFIXES
ROSBAG2_METADATA: Final = 'metadata.yaml'
LOOPS_TABLE: Final = 'loops.csv'
BAGS_TABLE: Final = 'bags.csv'
SUMMARY_SUFFIX: Final = '.summary.json'
SIDECAR_SUFFIX: Final = '.batch.json'
#: Status of a bag in ``bags.csv``.
STATUS_OK: Final = 'ok'
STATUS_SKIPPED: Final = 'skipped'      # outputs complete and up to date: not replayed
STATUS_FAILED: Final = 'failed'
#: Sidecar states: written before the replay (the names are the batch's) and after it.
_STARTED: Final = 'started'
_COMPLETE: Final = 'complete'
#: The sources whose code decides the outputs (a change to any re-runs every bag).
_CODE_PARTS: Final = ('core', 'io', 'replay.py', 'errors.py', '__init__.py')
_PACKAGE_DIR: Final = Path(__file__).resolve().parent


@dataclass(frozen=True)
class BagJob:
    """One bag to replay: its input and output paths, the flat parameter overrides and the
    read limits."""

    name: str
    input: str
    output: str
    summary: str
    sidecar: str
    parameters: Mapping[str, Any]
    fingerprint: str
    force: bool = False
    limits: ReadLimits = DEFAULT_LIMITS


@dataclass
class BagRecord:
    """What happened to one bag (small: it travels back from a worker).

    ``status``: ``ok``, ``skipped`` or ``failed`` (then ``error`` says why, on one line).
    ``wall_s``: the replay's wall time (for a skipped bag, that of the run that made it).
    """

    name: str
    input: str
    status: str
    samples: int = 0
    rejections: dict[str, int] = field(default_factory=dict)
    loops: int = 0
    damage: str = ''
    wall_s: float = 0.0
    error: str = ''
    #: WARNs by kind (:data:`satphase.core.report.WARNING_KINDS`), as in the summary.
    warnings: dict[str, int] = field(default_factory=dict)


@dataclass
class Progress:
    """The batch so far, handed to the progress callback after every bag.

    Attributes
    ----------
    done, total : int
        Bags finished (skipped ones included) and bags in the batch.
    failed : int
        Bags failed so far.
    samples : int
        Samples replayed by this run (skipped bags not counted).
    elapsed_s : float
        Wall time since the first job was handed to the engine.
    """

    done: int
    total: int
    failed: int = 0
    samples: int = 0
    elapsed_s: float = 0.0

    @property
    def samples_per_s(self) -> float:
        """Fleet throughput of this run, samples per second of wall time."""
        return self.samples / self.elapsed_s if self.elapsed_s > 0 else 0.0


@dataclass
class BatchOutcome:
    """The batch's records, in input order, and its tables."""

    records: list[BagRecord]
    loops_table: str
    bags_table: str
    elapsed_s: float
    #: False when the tables were kept as they were (no new result, and a bag failed).
    tables_written: bool = True

    @property
    def failed(self) -> list[BagRecord]:
        """The bags that failed."""
        return [r for r in self.records if r.status == STATUS_FAILED]

    def count(self, status: str) -> int:
        """How many bags ended with ``status``."""
        return sum(1 for r in self.records if r.status == status)


#: ``execute(jobs, on_record)``: run every job (:func:`run_job`), call ``on_record`` with
#: each record as it comes, in any order (an engine: :func:`run_sequential`, Dask).
Executor = Callable[[Sequence[BagJob], Callable[[BagRecord], None]], None]


# ----------------------------------------------------------------------------- inputs


def _is_hidden(name: str) -> bool:
    return name.startswith('.')


def _is_rosbag2_folder(path: Path) -> bool:
    return (path / ROSBAG2_METADATA).is_file()


def _search(root: str, skip: Sequence[str]) -> list[str]:
    """The bags under the directory ``root`` (sorted walk; hidden entries, ``skip``
    directories and the insides of rosbag2 folders are not searched)."""
    found: list[str] = []
    for dirpath, dirnames, filenames in os.walk(root, followlinks=False):
        kept = []
        for d in sorted(dirnames):
            sub = os.path.join(dirpath, d)
            if _is_hidden(d) or any(_same(sub, s) for s in skip):
                continue
            if _is_rosbag2_folder(Path(sub)):
                found.append(sub)
            else:
                kept.append(d)
        dirnames[:] = kept
        found.extend(os.path.join(dirpath, f) for f in sorted(filenames)
                     if not _is_hidden(f) and f.endswith(BAG_SUFFIXES))
    return sorted(found)


def _same(a: str, b: str) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def discover_inputs(inputs: Iterable[str], outdir: str | None = None) -> list[str]:
    """The bags ``inputs`` name, in order: bag files (``.mcap``, ``.db3``), rosbag2 folders,
    and the bags found in other directories (searched recursively; ``outdir`` and hidden
    entries skipped). A bag named twice (same file) counts once.

    Raises :class:`UsageError` for a missing input, a file that is not a bag, a directory
    holding none, or no input at all.
    """
    skip = [outdir] if outdir is not None else []
    bags: list[str] = []
    for text in inputs:
        path = Path(text)
        if not os.path.lexists(text):
            raise UsageError(f'input {text} does not exist')
        if path.is_file():
            if not text.endswith(BAG_SUFFIXES):
                raise UsageError(f'input {text} is not a bag (.mcap, .db3 or a rosbag2 folder)')
            bags.append(text)
        elif path.is_dir():
            found = [text] if _is_rosbag2_folder(path) else _search(text, skip)
            if not found:
                raise UsageError(f'input directory {text} holds no bag (.mcap, .db3 or '
                                 'rosbag2 folder)')
            bags.extend(found)
        else:
            raise UsageError(f'input {text} is neither a bag file nor a directory')
    if not bags:
        raise UsageError('no input bags')
    unique: list[str] = []
    seen: set[str] = set()
    for bag in bags:
        key = os.path.realpath(bag)
        if key not in seen:
            seen.add(key)
            unique.append(bag)
    return unique


def bag_name(path: str) -> str:
    """The output name of a bag: its file name without ``.mcap``/``.db3``, or its folder's."""
    name = Path(path).name or Path(os.path.realpath(path)).name
    for suffix in BAG_SUFFIXES:
        if name.endswith(suffix) and len(name) > len(suffix):
            return name[:-len(suffix)]
    return name


# ----------------------------------------------------------------------------- fingerprint


@lru_cache(maxsize=1)
def code_fingerprint() -> str:
    """sha256 of the satphase sources that decide a replay's outputs."""
    digest = hashlib.sha256()
    for part in _CODE_PARTS:
        base = _PACKAGE_DIR / part
        files = sorted(base.rglob('*.py')) if base.is_dir() else [base]
        for file in files:
            digest.update(str(file.relative_to(_PACKAGE_DIR)).encode() + b'\0')
            digest.update(file.read_bytes() + b'\0')
    return digest.hexdigest()


def parameters_fingerprint(parameters: Mapping[str, Any],
                           limits: ReadLimits = DEFAULT_LIMITS) -> str:
    """sha256 of the parameter overrides, the satphase version and code, and the read
    limits where not the defaults (a limit met changes what is read): what, besides the
    input bag, decides a replay's outputs."""
    decided: dict[str, Any] = {'parameters': parameters, 'satphase': __version__,
                               'code': code_fingerprint()}
    if limits != DEFAULT_LIMITS:
        decided['limits'] = asdict(limits)
    text = json.dumps(decided, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode('utf-8')).hexdigest()


def plan_jobs(bags: Sequence[str], outdir: str, parameters: Mapping[str, Any], *,
              force: bool = False, limits: ReadLimits = DEFAULT_LIMITS) -> list[BagJob]:
    """One job per bag; two bags of one name are refused (:class:`UsageError`): neither
    may overwrite the other's outputs, and a suffix would make names depend on order."""
    fingerprint = parameters_fingerprint(parameters, limits)
    by_name: dict[str, str] = {}
    jobs = []
    for bag in bags:
        name = bag_name(bag)
        if name in by_name:
            raise UsageError(f'inputs {by_name[name]} and {bag} would both write '
                             f'{os.path.join(outdir, name)}.mcap; rename one or batch them '
                             'into separate output directories')
        by_name[name] = bag
        stem = os.path.join(outdir, name)
        jobs.append(BagJob(name=name, input=bag, output=stem + '.mcap',
                           summary=stem + SUMMARY_SUFFIX, sidecar=stem + SIDECAR_SUFFIX,
                           parameters=dict(parameters), fingerprint=fingerprint, force=force,
                           limits=limits))
    return jobs


# ----------------------------------------------------------------------------- up to date


def _input_files(path: str) -> list[str]:
    """The files of a bag: the file itself, or a rosbag2 folder's regular files."""
    if os.path.isdir(path):
        return sorted(os.path.join(path, f) for f in os.listdir(path)
                      if os.path.isfile(os.path.join(path, f)))
    return [path]


def _signature(path: str) -> list[int]:
    st = os.stat(path)
    return [st.st_size, st.st_mtime_ns]


def _input_signature(path: str) -> dict[str, list[int]]:
    return {os.path.basename(f) if f != path else '': _signature(f)
            for f in _input_files(path)}


def _read_json(path: str) -> Any:
    try:
        with open(path, 'rb') as stream:
            return json.loads(stream.read().decode('utf-8'))
    except (OSError, ValueError):
        return None


def is_up_to_date(job: BagJob) -> bool:
    """True if the job's outputs are the complete ones a batch with the same fingerprint
    made from the input as it is now: the sidecar says so, the outputs have the sizes and
    times it recorded, and are newer than every file of the input."""
    if job.force:
        return False
    record = _read_json(job.sidecar)
    if not isinstance(record, dict) or record.get('state') != _COMPLETE:
        return False
    try:
        outputs = [_signature(job.output), _signature(job.summary)]
        inputs = _input_signature(job.input)
    except OSError:
        return False
    newest_input = max(mtime for _size, mtime in inputs.values())
    return (record.get('fingerprint') == job.fingerprint
            and record.get('input') == os.path.realpath(job.input)
            and record.get('input_files') == inputs
            and record.get('outputs') == outputs
            and all(mtime >= newest_input for _size, mtime in outputs))


def _write_sidecar(job: BagJob, document: Mapping[str, Any]) -> None:
    target = AtomicFile(job.sidecar, overwrite=True, error=SatphaseError)
    try:
        target.stream.write((json.dumps(document, indent=2, sort_keys=True) + '\n')
                            .encode('utf-8'))
        target.commit()
    finally:
        target.discard()


def _skipped_record(job: BagJob) -> BagRecord:
    record = _read_json(job.sidecar) or {}
    return replace(_record_from_summary(job, _read_json(job.summary)), status=STATUS_SKIPPED,
                   wall_s=float(record.get('wall_s', 0.0)))


def _record_from_summary(job: BagJob, summary: Any) -> BagRecord:
    return BagRecord(name=job.name, input=job.input, status=STATUS_OK,
                     samples=int(summary['samples']), rejections=dict(summary['rejections']),
                     loops=len(summary['loops']), damage=summary['damage'] or '',
                     warnings=dict(summary.get('warnings') or {}))


# ----------------------------------------------------------------------------- the job


def _one_line(text: str) -> str:
    return text.replace('\r', '\\r').replace('\n', '\\n')


def failed_record(job: BagJob, error: str, wall_s: float = 0.0) -> BagRecord:
    """The record of a bag that failed with ``error``."""
    return BagRecord(name=job.name, input=job.input, status=STATUS_FAILED, wall_s=wall_s,
                     error=_one_line(error))


def run_job(job: BagJob) -> BagRecord:
    """Replay one bag as ``satphase replay`` does, and record the outputs in its sidecar.

    Never raises for a bad bag: the record says why it failed. Outputs already there are
    replaced only when a batch made them (a sidecar exists) or with ``force``.
    """
    start = time.perf_counter()
    try:
        if not job.force and not os.path.lexists(job.sidecar):
            for path in (job.output, job.summary):
                if os.path.lexists(path):
                    raise SatphaseError(f'{path} exists and no batch made it (no '
                                        f'{job.sidecar}); use --force to replace it')
        base = {'input': os.path.realpath(job.input), 'fingerprint': job.fingerprint,
                'satphase': __version__}
        # The names become the batch's before the replay; an existing sidecar (a batch's
        # names already) is left as it is until the replay has succeeded: a failed run
        # keeps the previous outputs and their record valid.
        claimed = not os.path.lexists(job.sidecar)
        if claimed:
            _write_sidecar(job, {**base, 'state': _STARTED})
        # Taken before the replay: an input changed meanwhile is not up to date next time.
        inputs = _input_signature(job.input)
        try:
            result = replay_bag(job.input, job.output, job.parameters, overwrite=True,
                                summary_path=job.summary, limits=job.limits)
        except BaseException:
            if claimed and not any(os.path.lexists(p) for p in (job.output, job.summary)):
                _unlink(job.sidecar)    # nothing was made: leave no trace
            raise
        wall = time.perf_counter() - start
        _write_sidecar(job, {**base, 'state': _COMPLETE, 'wall_s': wall,
                             'input_files': inputs,
                             'outputs': [_signature(job.output), _signature(job.summary)]})
    except (SatphaseError, OSError) as err:
        return failed_record(job, str(err), time.perf_counter() - start)
    except Exception as err:    # a bug must fail its bag alone, and say what it was
        return failed_record(job, f'unexpected {type(err).__name__}: {err}',
                             time.perf_counter() - start)
    return BagRecord(name=job.name, input=job.input, status=STATUS_OK, samples=result.samples,
                     rejections=dict(result.rejections), loops=len(result.loops),
                     damage=result.damage or '', wall_s=wall,
                     warnings=dict(result.warnings))


def _unlink(path: str) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


def run_sequential(jobs: Sequence[BagJob], on_record: Callable[[BagRecord], None]) -> None:
    """The trivial engine: every job in this process, one after the other."""
    for job in jobs:
        on_record(run_job(job))


# ----------------------------------------------------------------------------- tables

#: The loop fields, in declaration order, and the loop table's header.
LOOP_FIELDS: Final = tuple(f.name for f in fields(LoopEvent))


def _header(name: str, unit: str) -> str:
    return f'{name} [{unit}]' if unit else name


def _cell(value: Any) -> str:
    """A table cell: floats in shortest round-trip form (as in the summary JSON), None
    empty."""
    if value is None:
        return ''
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _csv_text(rows: Iterable[Sequence[str]]) -> bytes:
    text = io.StringIO()
    writer = csv.writer(text, lineterminator='\n')
    writer.writerows(rows)
    return text.getvalue().encode('utf-8')


def _write_file(path: str, data: bytes) -> None:
    target = AtomicFile(path, overwrite=True, error=SatphaseError)
    try:
        target.stream.write(data)
        target.commit()
    finally:
        target.discard()


def write_tables(outdir: str, jobs: Sequence[BagJob], records: dict[str, BagRecord]
                 ) -> tuple[str, str]:
    """Write ``loops.csv`` (from the summaries on disk) and ``bags.csv``; return their paths.

    A bag whose summary cannot be read back is marked failed in ``records``.
    """
    loop_rows: list[list[str]] = [['bag'] + [_header(f, LOOP_FIELD_UNITS[f])
                                             for f in LOOP_FIELDS]]
    extra_reasons: set[str] = set()
    for job in jobs:
        record = records[job.name]
        if record.status == STATUS_FAILED:
            continue
        summary = _read_json(job.summary)
        if not isinstance(summary, dict) or not isinstance(summary.get('loops'), list):
            records[job.name] = failed_record(job, f'summary {job.summary} cannot be read back',
                                              record.wall_s)
            continue
        for loop in summary['loops']:
            loop_rows.append([job.name] + [_cell(loop.get(f)) for f in LOOP_FIELDS])
        extra_reasons.update(set(record.rejections) - set(REJECTION_REASONS))
    reasons = list(REJECTION_REASONS) + sorted(extra_reasons)
    bag_rows: list[list[str]] = [
        ['bag', 'input', 'status', 'samples', 'rejected']
        + [f'rejected_{reason}' for reason in reasons]
        + ['loops', 'warnings'] + [f'warn_{kind}' for kind in WARNING_KINDS]
        + ['damage', _header('wall_time', 's'), 'error']]
    for job in jobs:
        r = records[job.name]
        warned = warning_counts(r.warnings)
        bag_rows.append([r.name, r.input, r.status, str(r.samples),
                         str(sum(r.rejections.values()))]
                        + [str(r.rejections.get(reason, 0)) for reason in reasons]
                        + [str(r.loops), str(sum(warned.values()))]
                        + [str(n) for n in warned.values()]
                        + [r.damage, f'{r.wall_s:.3f}', r.error])
    loops_path = os.path.join(outdir, LOOPS_TABLE)
    bags_path = os.path.join(outdir, BAGS_TABLE)
    _write_file(loops_path, _csv_text(loop_rows))
    _write_file(bags_path, _csv_text(bag_rows))
    return loops_path, bags_path


def _remove_stale_temporaries(jobs: Sequence[BagJob]) -> None:
    """Remove what a killed or interrupted writer left (no job is running any more)."""
    for job in jobs:
        for path in (job.output, job.summary, job.sidecar):
            for temp in partial_paths(path):
                try:
                    os.unlink(temp)
                except OSError:
                    pass


# ----------------------------------------------------------------------------- the batch


def prepare_outdir(outdir: str) -> None:
    """Create OUTDIR if needed; refuse one that is not a directory."""
    try:
        mode = os.stat(outdir).st_mode
    except FileNotFoundError:
        try:
            os.makedirs(outdir)
        except OSError as err:
            raise SatphaseError(f'cannot create {outdir}: {err.strerror or err}') from err
        return
    except OSError as err:
        raise SatphaseError(f'cannot use {outdir}: {err.strerror or err}') from err
    if not stat.S_ISDIR(mode):
        raise UsageError(f'output {outdir} is not a directory')


def _input_bytes(job: BagJob) -> int:
    """Bytes of a job's input (a rosbag2 folder: its files), 0 if it cannot be read (the
    job then fails in its own replay, with the reason)."""
    path = Path(job.input)
    try:
        if path.is_dir():
            return sum(f.stat().st_size for f in path.iterdir() if f.is_file())
        return path.stat().st_size
    except OSError:
        return 0


def run_batch(jobs: Sequence[BagJob], outdir: str, execute: Executor, *,
              on_progress: Callable[[Progress], None] | None = None) -> BatchOutcome:
    """Run the jobs that are not up to date on ``execute``, then write the fleet tables
    (OUTDIR is created if needed).

    ``on_progress`` is called once the skipped bags are counted and after every bag.
    Temporaries of interrupted writers are removed at the end, even on Ctrl-C.
    """
    prepare_outdir(outdir)
    records: dict[str, BagRecord] = {}
    pending = []
    for job in jobs:
        try:
            if is_up_to_date(job):
                records[job.name] = _skipped_record(job)
                continue
        except (KeyError, TypeError, ValueError):   # a summary that does not read back
            pass
        pending.append(job)
    # Largest first (the longest-processing-time rule): the last bags handed out are small
    # ones, so the workers finish close together instead of one replaying a big bag alone.
    pending.sort(key=_input_bytes, reverse=True)
    progress = Progress(done=len(records), total=len(jobs))
    start = time.perf_counter()

    def on_record(record: BagRecord) -> None:
        records[record.name] = record
        progress.done += 1
        progress.failed += record.status == STATUS_FAILED
        progress.samples += record.samples
        progress.elapsed_s = time.perf_counter() - start
        if on_progress is not None:
            on_progress(progress)

    if on_progress is not None:
        on_progress(progress)
    try:
        if pending:
            execute(pending, on_record)
    finally:
        _remove_stale_temporaries(pending)
    for job in pending:
        if job.name not in records:     # an engine that lost a job must not pass as done
            records[job.name] = failed_record(job, 'the engine returned no result for it')
    loops_path = os.path.join(outdir, LOOPS_TABLE)
    bags_path = os.path.join(outdir, BAGS_TABLE)
    # Tables that exist are kept as they were when this run produced no new result and a
    # bag failed: a failed run must not erase the rows of earlier good ones.
    write = (any(records[job.name].status == STATUS_OK for job in pending)
             or not any(r.status == STATUS_FAILED for r in records.values())
             or not (os.path.lexists(loops_path) and os.path.lexists(bags_path)))
    if write:
        loops_path, bags_path = write_tables(outdir, jobs, records)
    return BatchOutcome(records=[records[job.name] for job in jobs], loops_table=loops_path,
                        bags_table=bags_path, elapsed_s=time.perf_counter() - start,
                        tables_written=write)
