"""``satphase report``: the HTML file, its figures and their data, the loop table's units."""

from __future__ import annotations

import dataclasses
import json
import math
import re
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from satphase.core.kernel import active_kernel
from satphase.core.report import LOOP_FIELD_UNITS, loop_columns
from satphase.core.rotation import quat_conjugate, quat_multiply
from satphase.core.scenarios import make_scenario
from satphase.core.types import LoopEvent
from satphase.errors import MissingTopicsError, SatphaseError
from satphase.io import messages as M
from satphase.io.metadata import parameters_metadata
from satphase.io.writer import BagWriter
from satphase.replay import replay_bag

pytest.importorskip('matplotlib')

from satphase.figures import (MAX_LINE_POINTS, _separatrix, build_figures,  # noqa: E402
                              figure_names, minmax_decimate)
from satphase.html_report import write_report  # noqa: E402
from satphase.run_data import load_run  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SAMPLE = ROOT / 'bags' / 'antenna_axis3_60s.mcap'
T0 = 1_767_225_600 * 10**9
ALL_FIGURES = {'phases', 'residuals', 'momentum_sphere', 'energy', 'telemetry',
               'attitude_error'}


class _Page(HTMLParser):
    """Every figure id, every reference (src, href, CSS url()), the loop table's cells."""

    def __init__(self) -> None:
        super().__init__()
        self.figures: list[str] = []
        self.references: list[str] = []
        self.tags: set[str] = set()
        self.header: list[str] = []
        self.rows: list[list[str | None]] = []
        self._in_loops = False
        self._in_head = False

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.tags.add(tag)
        for key in ('src', 'href', 'srcset', 'poster', 'data', 'action', 'background'):
            if a.get(key):
                self.references.append(a[key])
        self.references += re.findall(r'url\(([^)]*)\)', a.get('style') or '')
        if tag == 'figure':
            self.figures.append(a.get('id', ''))
        if tag == 'table' and a.get('id') == 'loop-table':
            self._in_loops = True
        if self._in_loops and tag == 'thead':
            self._in_head = True
        if self._in_loops and tag == 'tr' and not self._in_head:
            self.rows.append([])
        if self._in_loops and tag == 'td':
            self.rows[-1].append(a.get('data-value'))

    def handle_endtag(self, tag):
        if tag == 'table':
            self._in_loops = False
        if tag == 'thead':
            self._in_head = False

    def handle_data(self, data):
        if self._in_head and data.strip():
            self.header.append(data.strip())
        self.references += re.findall(r'url\(([^)]*)\)', data)
        self.references += re.findall(r'@import\s+(\S+)', data)


def _parse(path: Path) -> _Page:
    page = _Page()
    page.feed(path.read_text(encoding='utf-8'))
    return page


def _check_self_contained(page: _Page) -> None:
    assert page.references, 'the figures are images: there must be references'
    for ref in page.references:
        assert ref.startswith('data:image/png;base64,'), f'external reference {ref[:60]!r}'
    assert not page.tags & {'script', 'link', 'iframe', 'object', 'embed'}


#: Loop fields shown as UTC in the table (the raw ns in data-value).
STAMP_FIELDS = {'start_ns', 'end_ns', 'separatrix_crossing_ns'}


def _table_header() -> list[str]:
    """The loop table's header: the warnings column, then every loop field with its unit
    (stamps: UTC)."""
    return ['warnings'] + [f'{n} [UTC]' if n in STAMP_FIELDS else f'{n} [{u}]' if u else n
                           for n, u in loop_columns()]


def _loops_in_table(page: _Page) -> list[dict]:
    names = ['warnings'] + [name for name, _unit in loop_columns()]
    return [dict(zip(names, row)) for row in page.rows]


def _line(figure, gid):
    found = [line for ax in figure.figure.axes for line in ax.get_lines()
             if line.get_gid() == gid]
    assert len(found) == 1, f'{figure.name}: {len(found)} lines {gid!r}'
    return found[0]


# ----------------------------------------------------------------------------- units


def test_every_loop_field_has_a_unit():
    fields = [f.name for f in dataclasses.fields(LoopEvent)]
    assert [name for name, _unit in loop_columns()] == fields
    assert set(LOOP_FIELD_UNITS) == set(fields), 'units for fields LoopEvent does not have'
    # An angle is in rad, an energy in J (by name), so a new field cannot take a wrong unit
    # by copy and paste without this failing.
    for name, unit in loop_columns():
        if name.startswith('theta_') or name in ('formula_residual', 'closure_gap'):
            assert unit == 'rad', name
        if name.startswith('energy_'):
            assert unit == 'J', name


# ----------------------------------------------------------------------------- reports


@pytest.fixture(scope='module')
def sample_summary(tmp_path_factory) -> dict:
    """The replay of the sample bag, as ``satphase replay --summary`` writes it."""
    tmp = tmp_path_factory.mktemp('summary')
    result = replay_bag(SAMPLE, tmp / 'out.mcap', summary_path=tmp / 's.json')
    summary = json.loads((tmp / 's.json').read_text())
    assert summary['loops'] == [loop.to_dict() for loop in result.loops]
    return summary


@pytest.mark.slow
def test_report_of_the_sample_bag(tmp_path, sample_summary):
    out, pngs = tmp_path / 'report.html', tmp_path / 'figures'
    result = write_report(SAMPLE, out, png_dir=pngs)
    assert result.replayed            # telemetry only: replayed in memory
    assert set(result.figures) == ALL_FIGURES    # the sample bag has the truth
    page = _parse(out)
    _check_self_contained(page)
    assert page.figures == [f'fig-{name}' for name in result.figures]
    for name in result.figures:
        png = (pngs / f'{name}.png').read_bytes()
        assert png.startswith(b'\x89PNG\r\n\x1a\n')
        assert f'data:image/png;base64,{__import__("base64").b64encode(png).decode()}' \
            in out.read_text()
    # The loop table: one row per loop, every field, exact values equal to the summary's.
    assert page.header == _table_header()
    rows = _loops_in_table(page)
    assert len(rows) == len(sample_summary['loops']) >= 2
    for row, loop in zip(rows, sample_summary['loops']):
        for name, value in loop.items():
            if isinstance(value, float):
                assert float(row[name]) == value, name
            elif isinstance(value, int):
                assert int(row[name]) == value, name
    text = out.read_text()
    assert 'samples accepted</th><td>1201<' in text
    assert f'kernel</th><td>{sample_summary["kernel"]}<' in text
    assert sample_summary['kernel'] == active_kernel() and 'integrator</th><td>auto' in text
    assert not list(tmp_path.glob('.*partial*')) and not list(pngs.glob('.*partial*'))


def test_plotted_phases_are_the_summary_values(sample_summary):
    run = load_run(SAMPLE)
    figures = {f.name: f for f in build_figures(run)}
    assert set(figures) == set(figure_names(run)) == ALL_FIGURES
    loops = sample_summary['loops']
    phases = figures['phases']
    for name in ('theta_m', 'theta_geometric', 'theta_dynamic', 'theta_integrated'):
        assert list(_line(phases, name).get_ydata()) == [loop[name] for loop in loops]
    ends = [(loop['end_ns'] - run.span_ns[0]) * 1e-9 for loop in loops]
    assert list(_line(phases, 'theta_m').get_xdata()) == pytest.approx(ends, abs=1e-9)
    residual = _line(figures['residuals'], 'formula_residual').get_ydata()
    assert list(residual) == [abs(loop['formula_residual']) for loop in loops]
    unwrapped = _line(figures['energy'], 'theta_m_unwrapped').get_ydata()
    assert list(unwrapped) == [loop['theta_m_unwrapped'] for loop in loops]


@pytest.mark.slow
def test_report_of_a_replay_output(tmp_path, sample_summary):
    replayed = tmp_path / 'replayed.mcap'
    replay_bag(SAMPLE, replayed)
    out = tmp_path / 'r.html'
    result = write_report(replayed, out)
    assert not result.replayed        # the outputs recorded in the bag are used as they are
    page = _parse(out)
    _check_self_contained(page)
    assert set(page.figures) == {f'fig-{n}' for n in ALL_FIGURES}
    rows = _loops_in_table(page)
    assert [float(r['theta_m']) for r in rows] == [x['theta_m'] for x in sample_summary['loops']]
    text = out.read_text()
    assert 'read from the bag' in text and 'rejections</th><td>0 (none)' in text
    run = load_run(replayed)
    assert run.kernel == sample_summary['kernel'] and run.samples == sample_summary['samples']
    phases = {f.name: f for f in build_figures(run)}['phases']
    assert list(_line(phases, 'theta_m').get_ydata()) == \
        [loop['theta_m'] for loop in sample_summary['loops']]


def _bag_with_rejections(path: Path) -> tuple[list[int], dict]:
    """A 40 s antenna_axis3 bag with truth and three bad samples; (bad stamps, params)."""
    scenario = make_scenario('antenna_axis3')
    samples = scenario.sample(40.0, 20.0, T0)
    truth = scenario.truth([s.stamp_ns for s in samples])
    params = scenario.estimator_parameters()
    bad = {100: 'non_finite', 300: 'triangle_inequality', 500: 'not_positive_definite'}
    with BagWriter(path) as w:
        for topic in (M.TOPIC_INERTIA, M.TOPIC_INTERNAL_MOMENTUM, M.TOPIC_TRUTH_ATTITUDE):
            w.add_topic(topic, M.TOPIC_TYPES[topic])
        w.add_metadata('satphase.parameters', parameters_metadata(params))
        for k, (sample, state) in enumerate(zip(samples, truth)):
            inertia = sample.inertia
            if bad.get(k) == 'non_finite':
                inertia = (math.nan,) + inertia[1:]
            elif bad.get(k) == 'triangle_inequality':
                inertia = (1.0, 0.0, 0.0, 1.0, 0.0, 5.0)
            elif bad.get(k) == 'not_positive_definite':
                inertia = (-1.0, 0.0, 0.0, 2.0, 0.0, 2.5)
            stamp = sample.stamp_ns
            w.write(M.TOPIC_INERTIA, stamp,
                    M.encode_inertia_stamped(stamp, 'body', 1.0, (0.0, 0.0, 0.0), inertia))
            w.write(M.TOPIC_INTERNAL_MOMENTUM, stamp,
                    M.encode_vector3_stamped(stamp, 'body', sample.internal_momentum))
            w.write(M.TOPIC_TRUTH_ATTITUDE, stamp,
                    M.encode_quaternion_stamped(stamp, 'inertial', state.attitude))
    return [samples[k].stamp_ns for k in sorted(bad)], params


@pytest.mark.slow
def test_report_of_a_bag_with_rejections_and_truth(tmp_path):
    bag = tmp_path / 'bad.mcap'
    bad_stamps, _params = _bag_with_rejections(bag)
    out = tmp_path / 'bad.html'
    result = write_report(bag, out)
    assert set(result.figures) == ALL_FIGURES
    page = _parse(out)
    _check_self_contained(page)
    text = out.read_text()
    assert ('rejections</th><td>3 (non_finite: 1, not_positive_definite: 1, '
            'triangle_inequality: 1); 3 telemetry stamp(s) made no state') in text
    run = load_run(bag)
    assert list(run.rejected_stamps) == bad_stamps
    figures = {f.name: f for f in build_figures(run)}
    times = [(s - run.span_ns[0]) * 1e-9 for s in bad_stamps]
    for name in ('telemetry', 'energy', 'attitude_error'):
        marks = [line for ax in figures[name].figure.axes for line in ax.get_lines()
                 if line.get_gid() == 'rejected']
        assert marks, f'{name}: no rejected-sample marks'
        for line in marks:
            assert list(line.get_xdata()) == pytest.approx(times, abs=1e-12)
    # The attitude error is the angle between estimate and truth, by an independent route
    # (the scalar quaternion helpers), at every stamp both have.
    error = _line(figures['attitude_error'], 'attitude_error')
    assert len(error.get_ydata()) == run.samples
    truth = dict(zip(run.truth_stamps.tolist(), run.truth_attitude.tolist()))
    for k in (0, 7, run.samples // 2, run.samples - 1):
        q = tuple(run.attitude[k])
        d = quat_multiply(quat_conjugate(tuple(truth[int(run.state_stamps[k])])), q)
        angle = 2 * math.atan2(math.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2), abs(d[3]))
        assert error.get_ydata()[k] == pytest.approx(max(angle, error.get_ydata().min()),
                                                     rel=1e-9, abs=1e-300)
    # The estimator tracks the truth (the scenario's own accuracy: ~1e-13 rad, bar 1e-9).
    assert error.get_ydata().max() < 1e-9


@pytest.mark.slow
def test_report_without_truth_has_no_attitude_error_figure(tmp_path):
    bag = tmp_path / 'no_truth.mcap'
    scenario = make_scenario('rigid')
    samples = scenario.sample(30.0, 10.0, T0)
    with BagWriter(bag) as w:
        w.add_topic(M.TOPIC_INERTIA, M.TOPIC_TYPES[M.TOPIC_INERTIA])
        w.add_metadata('satphase.parameters',
                       parameters_metadata(scenario.estimator_parameters()))
        for s in samples:
            w.write(M.TOPIC_INERTIA, s.stamp_ns, M.encode_inertia_stamped(
                s.stamp_ns, 'body', 1.0, (0.0, 0.0, 0.0), s.inertia))
    result = write_report(bag, tmp_path / 'r.html')
    assert set(result.figures) == ALL_FIGURES - {'attitude_error'}
    assert 'no internal-momentum topic' in (tmp_path / 'r.html').read_text()


# ----------------------------------------------------------------------------- figures


def test_minmax_decimation_keeps_every_extreme():
    rng = np.random.default_rng(7)
    x = np.arange(100_003, dtype=float)
    y = np.cumsum(rng.normal(size=x.size))
    xs, ys, size = minmax_decimate(x, y)
    assert size > 1 and ys.size <= MAX_LINE_POINTS + 2
    assert ys.max() == y.max() and ys.min() == y.min()
    # Each bin contributes its own min and max, at their own x.
    for k in range(0, ys.size, 2):
        lo, hi = int(k // 2 * size), int(min((k // 2 + 1) * size, y.size))
        assert {ys[k], ys[k + 1]} == {y[lo:hi].min(), y[lo:hi].max()}
        assert y[int(xs[k])] == ys[k] and y[int(xs[k + 1])] == ys[k + 1]
    short = np.arange(10.0)
    assert minmax_decimate(short, short)[2] == 1


def test_separatrix_is_the_energy_of_axis_2():
    moments = np.array([1.0, 2.0, 2.5])
    radius = 1.7
    circles = _separatrix(moments, radius)
    assert circles is not None and len(circles) == 2
    for circle in circles:
        assert np.allclose(np.linalg.norm(circle, axis=1), radius, rtol=1e-14)
        energy = 0.5 * (circle ** 2 / moments).sum(axis=1)
        assert np.allclose(energy, radius ** 2 / (2 * moments[1]), rtol=1e-13)
    assert _separatrix(np.array([1.0, 2.0, 2.0]), radius) is None


def test_long_run_is_decimated_and_says_so(tmp_path):
    """A run longer than the figure's pixel columns is drawn as bins, noted on the figure."""
    run = load_run(SAMPLE)
    n = 30 * MAX_LINE_POINTS
    stamps = run.span_ns[0] + np.arange(n, dtype=np.int64) * 50_000_000
    long_run = dataclasses.replace(
        run, inertia_stamps=stamps, inertia6=np.tile(run.inertia6[:1], (n, 1)),
        momentum_stamps=stamps, internal_momentum=np.zeros((n, 3)))
    telemetry = {f.name: f for f in build_figures(long_run)}['telemetry']
    assert any('min/max of bins' in note for note in telemetry.notes)
    assert len(_line(telemetry, 'I1').get_xdata()) <= MAX_LINE_POINTS + 2


# ----------------------------------------------------------------------------- errors


@pytest.mark.slow
def test_report_refuses_to_overwrite_and_to_write_over_its_input(tmp_path):
    out = tmp_path / 'r.html'
    out.write_text('mine')
    with pytest.raises(SatphaseError, match='exists'):
        write_report(SAMPLE, out)
    assert out.read_text() == 'mine'
    with pytest.raises(SatphaseError, match='file of the input'):
        write_report(SAMPLE, SAMPLE, overwrite=True)
    (tmp_path / 'pngs').mkdir()
    (tmp_path / 'pngs' / 'phases.png').write_bytes(b'mine')
    with pytest.raises(SatphaseError, match='exists'):
        write_report(SAMPLE, tmp_path / 'new.html', png_dir=tmp_path / 'pngs')
    assert not (tmp_path / 'new.html').exists()    # nothing written unless everything is
    assert (tmp_path / 'pngs' / 'phases.png').read_bytes() == b'mine'


@pytest.mark.slow
def test_report_of_a_bag_without_telemetry(tmp_path):
    bag = tmp_path / 'empty.mcap'
    with BagWriter(bag) as w:
        w.add_topic(M.TOPIC_TRUTH_ATTITUDE, M.TOPIC_TYPES[M.TOPIC_TRUTH_ATTITUDE])
    with pytest.raises(MissingTopicsError):
        write_report(bag, tmp_path / 'r.html')
    run = subprocess.run([sys.executable, '-m', 'satphase.cli', 'report', str(bag), '-o',
                          str(tmp_path / 'r.html')], capture_output=True, text=True,
                         cwd=ROOT, timeout=120)
    assert run.returncode == 1
    assert run.stderr.startswith('error: ') and run.stderr.count('\n') == 1
    assert not (tmp_path / 'r.html').exists()


@pytest.mark.slow
def test_cli_report_with_png_and_parameters(tmp_path):
    out, pngs = tmp_path / 'r.html', tmp_path / 'png'
    run = subprocess.run([sys.executable, '-m', 'satphase.cli', 'report', str(SAMPLE), '-o',
                          str(out), '--png', str(pngs), '-p', 'integrator:=dop853'],
                         capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert run.returncode == 0, run.stderr
    assert sorted(p.stem for p in pngs.glob('*.png')) == sorted(ALL_FIGURES)
    assert 'integrator</th><td>dop853' in out.read_text()
    assert run.stderr == ''          # not a terminal: no bar


@pytest.mark.slow
def test_report_renders_in_a_headless_browser(tmp_path):
    """Debian's chromium, network cut off, shows the page with its figures drawn."""
    import shutil

    if not (shutil.which('chromium') or shutil.which('chromium-browser')):
        pytest.skip('chromium is not installed (apt-get install -y chromium)')
    from PIL import Image

    out, shot = tmp_path / 'r.html', tmp_path / 'shot.png'
    write_report(SAMPLE, out)
    run = subprocess.run(['bash', str(ROOT / 'tools' / 'screenshot_report.sh'), str(out),
                          str(shot), '1200,2400'], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    image = np.asarray(Image.open(shot).convert('RGB'), dtype=float)
    assert image.shape[:2] == (2400, 1200)
    # The figures are drawn (coloured pixels: the shaded sphere regions, the lines), not
    # broken-image boxes on a white page.
    colourful = (image.max(axis=2) - image.min(axis=2)) > 60
    assert colourful.mean() > 0.002


@pytest.mark.slow
def test_report_draws_the_stated_uncertainty(tmp_path):
    """With a noise stated (a simulated bag with a 4 Hz tracker, replayed with
    inertia_noise and measured_attitude_noise): the attitude error per inertial axis with
    its +-3 sigma band, by an independent route (the scalar quaternion helpers,
    /satphase/imu's covariance rotated to the inertial frame), theta_m's +-3 theta_m_sigma
    error bars, and the loop checks' combined sigma."""
    from satphase.core.rotation import quat_to_matrix, quat_to_rotvec
    from satphase.figures import attitude_error_band
    from satphase.simulate import simulate_bag

    bag = tmp_path / 'tracked.mcap'
    simulate_bag('antenna_axis3', bag, duration=60.0, rate=10.0, overrides={
        'measured_attitude_rate': 4.0, 'measured_attitude_noise': 1e-5})
    run = load_run(bag, {'inertia_noise': 1e-6, 'internal_momentum_noise': 1e-6,
                         'measured_attitude_noise': 1e-5})
    assert run.significance and run.imu_stamps.size == run.samples
    figures = {f.name: f for f in build_figures(run)}
    assert 'attitude_error_band' in figures
    stamps, error, sigma = attitude_error_band(run)
    assert stamps.size == run.samples
    truth = dict(zip(run.truth_stamps.tolist(), run.truth_attitude.tolist()))
    estimate = dict(zip(run.state_stamps.tolist(), run.attitude.tolist()))
    covariance = dict(zip(run.imu_stamps.tolist(), run.attitude_covariance.tolist()))
    for k in (0, 7, stamps.size // 2, stamps.size - 1):
        stamp = int(stamps[k])
        q = tuple(estimate[stamp])
        d = np.array(quat_to_rotvec(quat_multiply(quat_conjugate(q), tuple(truth[stamp]))))
        r = np.array(quat_to_matrix(q))
        c = r @ np.array(covariance[stamp]).reshape(3, 3) @ r.T
        assert error[k] == pytest.approx(r @ d, rel=1e-9, abs=1e-18)
        assert sigma[k] == pytest.approx(np.sqrt(np.diag(c)), rel=1e-12, abs=1e-300)
    band = [c for ax in figures['attitude_error_band'].figure.axes for c in ax.collections
            if c.get_gid() == 'band_z']
    assert len(band) == 1
    assert band[0].get_paths()[0].vertices[:, 1].max() == pytest.approx(
        3.0 * sigma[:, 2].max(), rel=1e-12)
    # theta_m's error bars: half-length 3 theta_m_sigma, centred on theta_m
    bars = [c for ax in figures['phases'].figure.axes for c in ax.collections
            if isinstance(c.get_gid(), str) and c.get_gid().startswith('theta_m_sigma')]
    segments = np.array(bars[0].get_segments())
    closed = [loop for loop in run.loops if loop.theta_m_sigma is not None]
    assert closed and len(segments) == len(closed)
    # (the ends are theta_m +- 3 sigma, |theta_m| < 2: their difference carries a few ulp of
    # 2, 4.4e-16 each)
    assert np.allclose(segments[:, 1, 1] - segments[:, 0, 1],
                       [6.0 * loop.theta_m_sigma for loop in closed], rtol=0.0, atol=2e-15)
    combined = _line(figures['phase_residual'], 'phase_residual_sigma')
    checked = [loop for loop in run.loops if loop.phase_residual_sigma is not None]
    assert checked and list(combined.get_ydata()) == [loop.phase_residual_sigma
                                                      for loop in checked]
