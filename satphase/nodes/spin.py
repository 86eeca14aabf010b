"""Spinning a node until shutdown or a condition (shared by the nodes and the CLI's)."""

from __future__ import annotations

from collections.abc import Callable

import rclpy
from rclpy.node import Node

__all__ = ['spin_node']


def spin_node(node: Node, until: Callable[[], bool] | None = None,
              timeout_sec: float = 0.1) -> None:
    """Spin ``node`` with the EventsExecutor (fast) until shutdown or ``until()`` is true."""
    try:
        from rclpy.experimental import EventsExecutor
        executor = EventsExecutor()
    except ImportError:  # pragma: no cover - older rclpy
        from rclpy.executors import SingleThreadedExecutor
        executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while rclpy.ok(context=node.context) and not (until is not None and until()):
            executor.spin_once(timeout_sec=timeout_sec)
    finally:
        executor.remove_node(node)
        executor.shutdown()
