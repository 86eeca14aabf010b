"""The documentation is checked like code.

* Every relative link of README.md, ARCHITECTURE.md and docs/*.md resolves: the file exists in
  the repository, and a ``#anchor`` names a heading of it (GitHub's slug rule).
* Every symbol ARCHITECTURE.md names exists where it says, found with ``ast`` (nothing is
  imported): a backticked module path followed by backticked names (``core/pipeline.py``
  ``TelemetryPipeline.feed_block``), a dotted reference (``io.reader.BagReader.raw_parts``) and
  the modules the layer table lists under each package.
* docs/parameters.md is a fresh generation of tools/generate_parameter_reference.py.
* The README keeps its promises: at most 300 lines, the set-up-and-demo and the test commands
  first, the warning thresholds it quotes equal to the defaults, nothing outside the repository.
* The README's quick start blocks run as written in an empty folder, each command exiting 0
  and writing its outputs.
"""
from __future__ import annotations

import ast
import fnmatch
import importlib.util
import re
import shlex
import shutil
import subprocess
import sys
from functools import cache
from pathlib import Path

import pytest

from satphase.core.parameters import predictor_spec

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / 'satphase'
DOCS = sorted((ROOT / 'docs').glob('*.md'))
LINKED = [ROOT / 'README.md', ROOT / 'ARCHITECTURE.md', *DOCS]
QUICKSTART_MARK = '<!-- quickstart:'

FENCE = re.compile(r'^```.*?^```[^\n]*$', re.M | re.S)
CODE_SPAN = re.compile(r'`([^`\n]+)`')
LINK = re.compile(r'!?\[([^\]\n]*)\]\(([^)\s]+)\)')
HEADING = re.compile(r'^(#{1,6})\s+(.+?)\s*#*\s*$', re.M)


def _text(path: Path) -> str:
    return path.read_text(encoding='utf-8')


def _prose(text: str) -> str:
    """The text without fenced blocks and code spans (links there are not links)."""
    return CODE_SPAN.sub('', FENCE.sub('', text))


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: its rendered text lower-cased, punctuation other than
    hyphens and underscores dropped, each space a hyphen."""
    text = LINK.sub(r'\1', heading).replace('`', '')
    text = re.sub(r'[*]', '', text).strip().lower()
    text = ''.join(c for c in text if c.isalnum() or c in ' -_')
    return text.replace(' ', '-')


@cache
def anchors(path: Path) -> frozenset[str]:
    """The anchors of a markdown file's headings (repeats get -1, -2, ... as on GitHub)."""
    seen: dict[str, int] = {}
    out = set()
    for match in HEADING.finditer(FENCE.sub('', _text(path))):
        base = slug(match.group(2))
        count = seen.get(base, 0)
        seen[base] = count + 1
        out.add(base if count == 0 else f'{base}-{count}')
    return frozenset(out)


def test_slug_follows_the_github_rule():
    assert slug('Loop events (`/satphase/loop_phase`)') == 'loop-events-satphaseloop_phase'
    assert slug("Open arcs, crossings and the paper's bounds") == \
        'open-arcs-crossings-and-the-papers-bounds'
    assert slug('The `--summary` JSON') == 'the---summary-json'


def _links(path: Path) -> list[str]:
    return [target for _, target in LINK.findall(_prose(_text(path)))]


def test_the_documents_exist_and_have_links():
    assert len(DOCS) >= 8
    assert all(_links(p) for p in (ROOT / 'README.md', ROOT / 'docs' / 'open_arcs.md'))


@pytest.mark.parametrize('path', LINKED, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(path):
    broken = []
    for target in _links(path):
        if re.match(r'^[a-z][a-z0-9+.-]*:', target):     # http:, https:, mailto:
            continue
        file_part, _, anchor = target.partition('#')
        dest = (path.parent / file_part).resolve() if file_part else path
        if not dest.is_relative_to(ROOT) or not dest.exists():
            broken.append(f'{target}: no such file in the repository')
        elif anchor and dest.suffix == '.md' and anchor not in anchors(dest):
            broken.append(f'{target}: no heading #{anchor} in {dest.relative_to(ROOT)}')
    assert not broken, f'{path.relative_to(ROOT)}: ' + '; '.join(broken)


# ----------------------------------------------------------------------------- ARCHITECTURE.md

def _defined(body: list[ast.stmt]) -> dict[str, ast.AST]:
    """Names a module or class body defines (functions, classes, assignments, fields) ->
    node; for a class also the ``self.NAME = ...`` of its methods."""
    out: dict[str, ast.AST] = {}
    for node in body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            out[node.name] = node
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for target in targets:
                for name in ast.walk(target):
                    if isinstance(name, ast.Name):
                        out[name.id] = node
    return out


def _members(cls: ast.ClassDef) -> dict[str, ast.AST]:
    out = _defined(cls.body)
    for node in ast.walk(cls):
        if isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store) \
                and isinstance(node.value, ast.Name) and node.value.id == 'self':
            out.setdefault(node.attr, node)
    return out


@cache
def _module_names(path: Path) -> dict[str, ast.AST]:
    return _defined(ast.parse(_text(path), filename=str(path)).body)


def _lookup(path: Path, dotted: str) -> str | None:
    """None if ``dotted`` (``Name``, ``Class.method``, ``TOPIC_*``) is defined in the module
    ``path``, else why not."""
    names = _module_names(path)
    first, *rest = dotted.split('.')
    if any(c in first for c in '*?['):
        return None if fnmatch.filter(names, first) else f'nothing matches {first}'
    node = names.get(first)
    for part in rest:
        if not isinstance(node, ast.ClassDef):
            return f'{first} is not a class with {part}' if node else f'no {first}'
        node = _members(node).get(part)
        first = part
    return None if node is not None else f'no {first}'


@cache
def _classes() -> dict[str, list[Path]]:
    """Class name -> the package modules that define it at top level."""
    out: dict[str, list[Path]] = {}
    for path in sorted(PACKAGE.rglob('*.py')):
        for name, node in _module_names(path).items():
            if isinstance(node, ast.ClassDef):
                out.setdefault(name, []).append(path)
    return out


def _lookup_class(dotted: str) -> str | None:
    """None if a class ``Name`` (with ``.member`` ...) named without its module exists in
    one of the package's modules."""
    paths = _classes().get(dotted.split('.')[0], [])
    if not paths:
        return 'no such class in satphase'
    whys = [_lookup(path, dotted) for path in paths]
    return None if None in whys else whys[0]


def _path(text: str, base: Path | None = None) -> Path | None:
    """A file or folder a backticked path names (from the repository, the package, or the
    folder of the table row), or None."""
    for root in filter(None, (base, ROOT, PACKAGE)):
        if (root / text).exists():
            return root / text
    return None


def _module_file(dotted: str) -> tuple[Path, str] | None:
    """(module file, rest) of a dotted reference such as ``io.reader.BagReader.raw_parts``."""
    parts = dotted.removeprefix('satphase.').split('.')
    for cut in range(len(parts), 0, -1):
        candidate = PACKAGE.joinpath(*parts[:cut]).with_suffix('.py')
        if candidate.exists():
            return candidate, '.'.join(parts[cut:])
    return None


def _dotted_problems(dotted: str) -> list[str]:
    located = _module_file(dotted)
    if located is None:
        return [f'{dotted}: no such module']
    why = _lookup(*located) if located[1] else None
    return [f'{dotted}: {why}'] if why else []


DOTTED_ROOTS = ('io', 'core', 'nodes', 'satphase')
IDENT = re.compile(r'^[A-Za-z_][\w.*]*$')
PATHLIKE = re.compile(r'^[\w./*-]+\.(py|c|h)$|^[\w.-]+(/[\w.*-]+)*/?$')
JOINERS = re.compile(r'^[\s,/()]*$')


def architecture_problems(text: str) -> tuple[list[str], int]:
    """What ARCHITECTURE.md names that is not where it says, and how many names were checked.
    """
    problems: list[str] = []
    checked = 0
    for fence in FENCE.findall(text):      # the diagram's dotted names
        for dotted in re.findall(r'(?<![\w.])(?:io|core|nodes)\.[\w.]*\w', fence):
            checked += 1
            problems += _dotted_problems(dotted)
    for line in FENCE.sub('', text).splitlines():
        cells = line.split('|') if line.startswith('|') else [line]
        row_dir = None
        for number, cell in enumerate(cells):
            spans = list(CODE_SPAN.finditer(cell))
            module: Path | None = None
            previous_end = 0
            for span in spans:
                value = span.group(1)
                joined = JOINERS.match(cell[previous_end:span.start()]) is not None
                previous_end = span.end()
                if module is not None and joined and IDENT.match(value) \
                        and not value.endswith(('.py', '.c', '.h')):
                    checked += 1
                    why = _lookup(module, value)
                    if why:
                        problems.append(f'{module.relative_to(ROOT)} {value}: {why}')
                    continue
                module = None
                if value.startswith(('/', '~')) or ' ' in value:
                    continue
                if '/' in value or value.endswith(('.py', '.c', '.h')):
                    if PATHLIKE.match(value) and '*' not in value:
                        found = _path(value, row_dir)
                        checked += 1
                        if found is None:
                            problems.append(f'{value}: no such file')
                        elif found.suffix == '.py':
                            module = found
                        elif number == 1 and found.is_dir():
                            row_dir = found
                    continue
                if '.' in value and value.split('.')[0] in DOTTED_ROOTS:
                    checked += 1
                    problems += _dotted_problems(value)
                    continue
                if re.match(r'^[A-Z][a-z]\w*(\.\w+)*$', value):
                    checked += 1
                    why = _lookup_class(value)
                    if why:
                        problems.append(f'{value}: {why}')
                    continue
                if row_dir is not None and number == 2 and re.match(r'^\w+$', value):
                    # the layer table: a module of the row's package (or a compiled one)
                    checked += 1
                    if not any((row_dir / (value + ext)).exists() for ext in ('.py', '.c', '')):
                        problems.append(f'{row_dir.relative_to(ROOT)}/{value}: no such module')
    return problems, checked


def test_every_symbol_architecture_names_exists_where_it_says():
    problems, checked = architecture_problems(_text(ROOT / 'ARCHITECTURE.md'))
    assert checked > 80, checked
    assert not problems, 'ARCHITECTURE.md: ' + '; '.join(problems)


def test_the_symbol_check_finds_a_stale_name():
    stale = ('| x | `core/pipeline.py` `TelemetryPipeline.feed_blok`, `no_such` |\n'
             'see `io.reader.BagReader.raw_partz` and `core/nowhere.py`\n'
             '| `satphase/core/` | `pipeline`, `nope` | numpy |\n'
             'then `TelemetryPipeline.feed_block` and `TelemetryPipeline.nothing`\n'
             '```\nbytes -> io.telemetry.feed_message -> io.telemetry.no_message\n```\n')
    problems, _ = architecture_problems(stale)
    assert len(problems) == 7, problems


# ----------------------------------------------------------------------------- parameters.md

def _tool(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / 'tools' / f'{name}.py')
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_parameter_reference_is_a_fresh_generation(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / 'tools'))     # as when run as a script
    tool = _tool('generate_parameter_reference')
    committed = _text(ROOT / tool.REFERENCE)
    assert committed == tool.render(), f'{tool.REFERENCE} is stale: run {tool.COMMAND}'


# ----------------------------------------------------------------------------- README.md

README = ROOT / 'README.md'


def test_readme_is_a_short_guide_whose_first_commands_are_demo_and_test():
    text = _text(README)
    assert len(text.splitlines()) <= 300
    first = FENCE.search(text)
    assert first is not None
    commands = [line.split('#')[0].strip() for line in first.group(0).splitlines()[1:-1]]
    assert commands == ['make demo', 'make test']
    makefile = _text(ROOT / 'Makefile')
    assert re.search(r'^demo: setup$', makefile, re.M) and re.search(r'^test: setup$',
                                                                     makefile, re.M)
    assert text.index('## Quick start') < len(text) // 3


@pytest.mark.parametrize('name', ['closure_gap_warn', 'phase_residual_warn',
                                  'attitude_residual_warn'])
def test_readme_quotes_the_warning_thresholds_defaults(name):
    quoted = re.findall(rf'`{name}` \(default ([^)\s]+)\)', _text(README))
    assert quoted, f'README.md does not quote the default of {name}'
    assert all(float(q) == predictor_spec(name).default for q in quoted), quoted


def test_nothing_points_outside_the_repository():
    guides = [README, ROOT / 'ARCHITECTURE.md', *DOCS]
    sources = [*guides, *PACKAGE.rglob('*.py'), *(ROOT / 'test').glob('*.py'),
               *(ROOT / 'tools').glob('*'), ROOT / 'Makefile', ROOT / 'setup.py']
    me = Path(__file__).resolve()
    outside = [str(p.relative_to(ROOT)) for p in sources if p.is_file() and p != me
               and re.search(r'\.\./shared|shared/PHYSICS\.md', p.read_text('utf-8', 'replace'))]
    assert not outside, 'point to docs/physics.md instead'
    # The guides speak to users: no dated measurements, no issue numbers in the README.
    dated = [str(p.relative_to(ROOT)) for p in guides
             if re.search(r'\b20\d\d-\d\d-\d\d\b', _text(p))]
    assert not dated
    assert not re.search(r'\bissue \d', _text(README), re.I)


def quickstart_blocks(text: str) -> list[list[str]]:
    """The commands of each fenced block right after a quick-start mark, comments dropped."""
    blocks = []
    for match in FENCE.finditer(text):
        before = text[:match.start()].rstrip().splitlines()
        if before and before[-1].startswith(QUICKSTART_MARK):
            lines = match.group(0).splitlines()[1:-1]
            blocks.append([line.split(' #')[0].strip() for line in lines
                           if line.strip() and not line.lstrip().startswith('#')])
    return blocks


def _outputs(argv: list[str]) -> list[str]:
    return [argv[i + 1] for i, arg in enumerate(argv[:-1])
            if arg in ('-o', '--output', '--summary')]


@pytest.mark.slow
def test_readme_quick_start_runs_as_written_in_an_empty_folder(tmp_path):
    blocks = quickstart_blocks(_text(README))
    assert len(blocks) >= 1 and blocks[0][0].startswith('satphase simulate')
    program = Path(sys.executable).with_name('satphase')
    satphase = str(program) if program.exists() else shutil.which('satphase')
    assert satphase, 'the satphase command is not installed'
    for number, block in enumerate(blocks):
        folder = tmp_path / f'block{number}'
        folder.mkdir()
        for command in block:
            argv = shlex.split(command)
            assert argv[0] == 'satphase', command
            run = subprocess.run([satphase, *argv[1:]], cwd=folder, capture_output=True,
                                 text=True, timeout=120)
            assert run.returncode == 0, f'{command}\n{run.stdout}\n{run.stderr}'
            for name in _outputs(argv):
                assert (folder / name).is_file() and (folder / name).stat().st_size > 0, \
                    f'{command} did not write {name}'
