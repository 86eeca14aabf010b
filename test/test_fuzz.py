"""A short deterministic run of the fuzzer (tools/fuzz.py) and checks of its own machinery.

One campaign of :data:`FUZZ_CASES` cases (fixed seed, 2 workers) runs once per session; one
test per failure check asserts that no case failed it (every check, none expected to fail).
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
_SPEC = importlib.util.spec_from_file_location('satphase_fuzz', ROOT / 'tools' / 'fuzz.py')
assert _SPEC is not None and _SPEC.loader is not None
fuzz = importlib.util.module_from_spec(_SPEC)
sys.modules['satphase_fuzz'] = fuzz  # the pool workers unpickle its functions by name
_SPEC.loader.exec_module(fuzz)

#: The short campaign: cases and seed (under 60 s on 2 cores).
FUZZ_CASES = 300
FUZZ_SEED = 20261213


@pytest.fixture(scope='module')
def report(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp('fuzz')
    return fuzz.run_campaign(FUZZ_CASES, FUZZ_SEED, out, workers=2)


@pytest.mark.slow
def test_campaign_ran_every_case(report: dict[str, Any]) -> None:
    assert report['cases'] == FUZZ_CASES
    assert sum(report['counts'].values()) == FUZZ_CASES
    # The mutations reach every ok outcome: a fuzzer that only ever errors tests nothing.
    for outcome in fuzz.OK_OUTCOMES:
        assert report['counts'][outcome] > 0, outcome


@pytest.mark.parametrize('check', fuzz.FAILURES)
@pytest.mark.slow
def test_no_case_fails(report: dict[str, Any], check: str) -> None:
    failing = report['failing_indices'][check]
    examples = [{k: c['spec'][k] for k in ('index', 'base', 'target', 'command', 'ops')}
                for cases in report['failing_cases'].values() for c in cases
                if check in c['failed']][:3]
    assert not failing, f'{len(failing)} cases fail {check!r}, e.g. {examples}'


# ----------------------------------------------------------------------------- the machinery


@pytest.fixture(scope='module')
def corpus(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp('fuzz-corpus') / 'corpus'
    fuzz.build_corpus(path)
    return path


def test_cases_are_a_function_of_seed_and_index(corpus: Path) -> None:
    first = [fuzz.make_case(corpus, 5, i, 0.02) for i in range(40)]
    assert first == [fuzz.make_case(corpus, 5, i, 0.02) for i in range(40)]
    assert first != [fuzz.make_case(corpus, 6, i, 0.02) for i in range(40)]
    assert {c['base'] for c in first} == set(fuzz.BASES)


_CLEAN_RUNS = [(base, 'inproc') for base, kind in sorted(fuzz.BASES.items()) if kind != 'cdr']
_CLEAN_RUNS += [pytest.param('clean.mcap', 'subprocess', marks=pytest.mark.slow),
                ('params.yaml', 'subprocess')]


@pytest.mark.parametrize('base, mode', _CLEAN_RUNS)
def test_clean_input_passes(corpus: Path, tmp_path: Path, base: str, mode: str) -> None:
    command = 'replay_params' if fuzz.BASES[base] == 'params' else 'replay'
    spec = {'index': -1, 'seed': 0, 'base': base, 'target': '', 'ops': [],
            'command': command, 'mode': mode}
    result = fuzz.Worker(corpus, tmp_path).run(spec)
    # The bag without its summary is read in full, its missing summary reported.
    expected = 'ok_damage_reported' if base == 'unindexed.mcap' else 'ok_clean'
    assert (result['outcome'], result['exit_code']) == (expected, 0), result['stderr_head']


def test_protection_of_mcap_mutations(corpus: Path) -> None:
    data = (corpus / 'clean.mcap').read_bytes()
    records = fuzz.mcap_records(data)
    assert data[records[-1].end:] == fuzz._MCAP_MAGIC
    chunk = next(r for r in records if r.opcode == fuzz._OP_CHUNK)
    metadata = next(r for r in records if r.opcode == 0x0C)
    assert fuzz.op_protection(data, ['flip', chunk.start + 40, 3]) == 'crc'
    assert fuzz.op_protection(data, ['byte', chunk.start, 0xff]) == 'index'  # opcode
    assert fuzz.op_protection(data, ['flip', metadata.start + 20, 3]) == ''
    assert fuzz.op_protection(data, ['rec_delete', records.index(metadata)]) == 'index'
    assert fuzz.op_protection(data, ['truncate', len(data) - 1]) == 'index'
    unindexed = (corpus / 'unindexed.mcap').read_bytes()
    assert fuzz.op_protection(unindexed, ['truncate', len(unindexed) - 1]) == ''
    assert fuzz.op_protection(unindexed, ['byte', chunk.start, 0xff]) == ''
    assert fuzz.op_protection(unindexed, ['flip', chunk.start + 40, 3]) == 'crc'
    # rosbags writes chunks without a CRC and a summary without one: only moves are seen.
    rosbags = next((corpus / 'r2_mcap').glob('*.mcap')).read_bytes()
    rosbags_chunk = next(r for r in fuzz.mcap_records(rosbags) if r.opcode == fuzz._OP_CHUNK)
    assert fuzz.op_protection(rosbags, ['flip', rosbags_chunk.start + 60, 3]) == ''
    assert fuzz.op_protection(rosbags, ['flip', len(rosbags) - 20, 3]) == ''
    swapped = fuzz.apply_byte_op(data, ['rec_swap', 1, 3])
    assert len(swapped) == len(data) and swapped != data
    assert sorted(swapped) == sorted(data)


@pytest.mark.parametrize('command', ['replay', 'recover'])
def test_a_duplicated_chunk_is_never_ok_clean(corpus: Path, tmp_path: Path,
                                              command: str) -> None:
    # Every message twice: the comparison with the clean run must see it, whatever the
    # reader does (today: silent_wrong_result; fixed: damage reported or an error).
    records = fuzz.mcap_records((corpus / 'clean.mcap').read_bytes())
    chunk = next(i for i, r in enumerate(records) if r.opcode == fuzz._OP_CHUNK)
    spec = {'index': -1, 'seed': 0, 'base': 'clean.mcap', 'target': '',
            'ops': [['rec_dup', chunk]], 'command': command, 'mode': 'inproc'}
    result = fuzz.Worker(corpus, tmp_path).run(spec)
    assert result['outcome'] in ('silent_wrong_result', 'ok_damage_reported',
                                 'error_one_line'), result
    if result['outcome'] == 'silent_wrong_result':
        assert '(62, 31)' in result['wrong'] and result['protection'] == 'index'


# Cases the 20,000-case run (seed 1) found after the issue-7 fixes were merged; each now
# reports damage or refuses in one line. (base, ops, command)
_LONG_RUN_FINDINGS = {
    'footer length changed (2^31)': ('clean.mcap', '', [['rec_len', -1, 2**31]], 'info'),
    'footer length changed (0)': ('clean.mcap', '', [['rec_len', -1, 0]], 'info'),
    'DataEnd shorter than its CRC': ('clean.mcap', '', [['rec_len', 'data_end', 1]], 'info'),
    # (case 6398) a summary offset beyond the file: was ValueError from seek
    'summary offset beyond the file': ('r2_mcap', 'r2_mcap.mcap',
                                       [['u32', 16974, 2**31]], 'info'),
    # (cases 17443, 18673) non-UTF-8 bytes in the sqlite schema: was UnicodeDecodeError
    'db3 schema not UTF-8 (recover)': ('alone.db3', '', [['byte', 3651, 128]], 'recover'),
    'db3 schema not UTF-8 (info)': ('alone.db3', '', [['byte', 3086, 255]], 'info'),
    # (issue 18's run, seed 1812, cases 2632 and 10662) a storage_identifier that is a list or
    # a mapping: was TypeError (unhashable) from the backend lookup
    'storage_identifier a list': ('r2_mcap', 'metadata.yaml', [['yaml', 'odd_value', 19, 18]],
                                  'info'),
    'storage_identifier a mapping': ('r2_db3', 'metadata.yaml',
                                     [['yaml', 'odd_value', 19, 15]], 'recover'),
}


@pytest.mark.parametrize('finding', sorted(_LONG_RUN_FINDINGS))
def test_long_run_findings_are_reported(corpus: Path, tmp_path: Path, finding: str) -> None:
    base, target, ops, command = _LONG_RUN_FINDINGS[finding]
    data = (corpus / base / target).read_bytes() if target else (corpus / base).read_bytes()
    records = fuzz.mcap_records(data) if base.endswith('.mcap') else []
    resolved = []
    for op in ops:
        if op[1] == 'data_end':
            op = [op[0], next(i for i, r in enumerate(records) if r.opcode == 0x0F), op[2]]
        elif op[1] == -1:
            op = [op[0], len(records) - 1, op[2]]
        resolved.append(op)
    spec = {'index': -1, 'seed': 0, 'base': base, 'target': target, 'ops': resolved,
            'command': command, 'mode': 'inproc'}
    result = fuzz.Worker(corpus, tmp_path).run(spec)
    assert result['outcome'] in ('ok_damage_reported', 'error_one_line'), result


def _run(**fields: Any) -> Any:
    return fuzz.Run(**{'exit_code': 0, 'stdout': '', 'stderr': '', **fields})


@pytest.mark.parametrize('run, checks, expected', [
    (_run(), {}, []),
    (_run(exit_code=1, stderr='error: in.mcap: bad chunk at byte 12\n'), {}, []),
    (_run(exit_code=1, stderr='error: in.yaml: not valid YAML\n  in line 3\n'), {},
     ['multi_line_error']),
    (_run(exit_code=1, stderr='warning\n'), {}, ['multi_line_error']),
    (_run(exit_code=None, escaped='Traceback (most recent call last):\nKeyError: 1\n'), {},
     ['traceback']),
    (_run(exit_code=None, escaped='MemoryError', memory_error=True), {}, ['rss_over']),
    (_run(rss_kib=fuzz.RSS_LIMIT_KIB + 1), {}, ['rss_over']),
    (_run(exit_code=None, timed_out=True), {}, ['timeout']),
    (_run(exit_code=2, stderr='usage: satphase\n'), {}, ['bad_exit_code']),
    (_run(exit_code=-11), {}, ['bad_exit_code']),
    (_run(), {'wrong': 'messages differ'}, ['silent_wrong_result']),
    (_run(exit_code=1, stderr='error: x\n'), {'partial_output': True, 'input_changed': True},
     ['input_changed', 'partial_output']),
])
def test_classify(run: Any, checks: dict[str, Any], expected: list[str]) -> None:
    spec = {'mode': 'inproc'}
    assert fuzz.classify(spec, run, checks) == expected


def test_subprocess_traceback_is_seen(tmp_path: Path) -> None:
    run = _run(exit_code=1, stderr='Traceback (most recent call last):\n  ...\nOSError\n')
    assert fuzz.classify({'mode': 'subprocess'}, run, {}) == ['traceback']


def _cdr_spec(decoder: str) -> dict[str, Any]:
    return {'index': -1, 'seed': 0, 'base': 'cdr', 'target': '0', 'ops': [],
            'command': decoder, 'mode': 'inproc'}


def test_cdr_seed_payloads_decode(corpus: Path, tmp_path: Path) -> None:
    worker = fuzz.Worker(corpus, tmp_path)
    for decoder in sorted(worker.seeds):
        assert worker.run(_cdr_spec(decoder))['outcome'] == 'ok_clean', decoder


def test_cdr_escape_other_than_decode_error_is_a_traceback(
        corpus: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from satphase.errors import DecodeError
    from satphase.io import messages

    worker = fuzz.Worker(corpus, tmp_path)

    def refuses(data: bytes) -> None:
        raise DecodeError('not this')

    def breaks(data: bytes) -> None:
        raise IndexError('offset past the end')

    monkeypatch.setattr(messages, 'decode_event', refuses)
    assert worker.run(_cdr_spec('decode_event'))['outcome'] == 'ok_clean'
    monkeypatch.setattr(messages, 'decode_event', breaks)
    result = worker.run(_cdr_spec('decode_vector3_stamped'))
    assert result['outcome'] == 'traceback'
    assert 'decode_event' in result['stderr_head'] and 'IndexError' in result['stderr_head']


# ----------------------------------------------------------------------------- valid inputs


def _legal_spec(command: str, **layout: Any) -> dict[str, Any]:
    return {'index': -1, 'seed': 0, 'base': 'legal.mcap', 'target': '',
            'ops': [['legal', layout]], 'command': command, 'mode': 'inproc'}


@pytest.mark.parametrize('command', sorted(fuzz.BAG_COMMANDS))
def test_a_legal_rewrite_reads_clean(corpus: Path, tmp_path: Path, command: str) -> None:
    spec = _legal_spec(command, padding=7, unknown_records=True, repeat_schemas=False,
                       chunk_crc=False, metadata_index=False, out_of_order=True)
    result = fuzz.Worker(corpus, tmp_path).run(spec)
    assert (result['outcome'], result['valid_input']) == ('ok_clean', True), result


def test_false_damage_is_caught(corpus: Path, tmp_path: Path,
                                monkeypatch: pytest.MonkeyPatch) -> None:
    # The oracle is the construction, not the reader: a reader reporting damage on a valid
    # file fails the case.
    from satphase.io.storage_mcap import McapStorage

    worker, spec = fuzz.Worker(corpus, tmp_path), _legal_spec('info', summary=False)
    assert worker.reference(spec)['damage'] is None   # the base, read before the patch
    monkeypatch.setattr(McapStorage, 'damage', property(lambda self: ['in.mcap: invented']))
    result = worker.run(spec)
    assert result['outcome'] == 'false_damage' and 'invented' in result['false_damage']


def test_legal_edits_are_recognised(corpus: Path) -> None:
    data = (corpus / 'clean.mcap').read_bytes()
    records = fuzz.mcap_records(data)
    data_end = next(r for r in records if r.opcode == fuzz._OP_DATA_END)
    footer = records[-1]
    chunk = next(r for r in records if r.opcode == fuzz._OP_CHUNK)
    assert fuzz.op_protection(data, ['u32', data_end.start + 9, 0]) == 'valid'
    assert fuzz.op_protection(data, ['u32', footer.start + 25, 0]) == 'valid'
    assert fuzz.op_protection(data, ['u32', data_end.start + 9, 1]) == ''
    # The data section CRC covers the chunk's: zeroing that one is damage.
    assert fuzz.op_protection(data, ['u32', chunk.start + 33, 0]) == 'crc'
    legal = fuzz.legal_variant(corpus, ['legal', {'data_crc': False, 'unknown_records': True}])
    unknown = next(r for r in fuzz.mcap_records(legal) if r.opcode >= 0x10)
    assert fuzz.op_protection(legal, ['flip', unknown.start + 10, 2]) == 'valid'
    chunk = next(r for r in fuzz.mcap_records(legal) if r.opcode == fuzz._OP_CHUNK)
    assert fuzz.op_protection(legal, ['u32', chunk.start + 33, 0]) == 'valid'


def test_legal_content_is_the_clean_bag(corpus: Path) -> None:
    # Read by mcap's own reader: what satphase reads from clean.mcap, message for message.
    from satphase.io.reader import open_bag

    content = fuzz.legal_content(corpus)
    expected = fuzz.mcap_variants.expected_messages(content)
    got = [(m.topic, m.log_time_ns, m.publish_time_ns, m.sequence, bytes(m.data))
           for m in open_bag(corpus / 'clean.mcap').messages()]
    assert got == expected and len(got) == 93
