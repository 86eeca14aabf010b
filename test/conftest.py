"""Test tiers: the ``ros`` and ``style`` markers, given here by file (one place to keep right).

``make test`` runs everything; ``make test-fast`` deselects ``slow``, ``ros`` and ``style``
(the markers are registered in setup.cfg). Individual slow tests carry ``@pytest.mark.slow``.
"""

from __future__ import annotations

import pytest

#: Files whose every test starts ROS 2 nodes or processes, or tests the nodes' own modules.
ROS_FILES = ('test_demo.py', 'test_recorder.py')
ROS_PREFIX = 'test_node_'
#: Files whose every test is a style or type gate (flake8, isort, mypy).
STYLE_FILES = ('test_style.py',)


def file_marker(name: str) -> str | None:
    """The marker every test of the file ``name`` gets, if any."""
    if name.startswith(ROS_PREFIX) or name in ROS_FILES:
        return 'ros'
    if name in STYLE_FILES:
        return 'style'
    return None


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        marker = file_marker(item.path.name)
        if marker is not None:
            item.add_marker(getattr(pytest.mark, marker))
