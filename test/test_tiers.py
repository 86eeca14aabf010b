"""The test tiers stay right: node tests are marked ``ros``, the fast tier names every marker."""

from __future__ import annotations

import configparser
import re
from pathlib import Path

from conftest import file_marker

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def test_every_file_that_starts_nodes_is_marked_ros():
    starts_nodes = [p.name for p in sorted(HERE.glob('test_*.py'))
                    if re.search(r'^import node_helpers', p.read_text('utf-8'), re.M)]
    assert starts_nodes
    assert [name for name in starts_nodes if file_marker(name) != 'ros'] == []


def test_the_fast_tier_leaves_out_every_registered_marker():
    config = configparser.ConfigParser()
    config.read(ROOT / 'setup.cfg')
    registered = {line.split(':')[0].strip()
                  for line in config['tool:pytest']['markers'].strip().splitlines()}
    assert '--strict-markers' in config['tool:pytest']['addopts']
    fast = re.search(r'^test-fast: setup\n\t.*-m "([^"]+)"', (ROOT / 'Makefile').read_text(),
                     re.M)
    assert fast is not None
    assert set(re.findall(r'not (\w+)', fast.group(1))) == registered == {'slow', 'ros', 'style'}
