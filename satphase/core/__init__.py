"""Physics core: numpy/scipy only (no rclpy, no mcap; a test checks this)."""

__all__: list[str] = []
