"""Physics core: numpy/scipy only (no rclpy, no mcap; a test checks this)."""
