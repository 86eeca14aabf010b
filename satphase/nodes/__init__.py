"""rclpy glue: the live nodes. Thin: all physics lives in satphase.core."""
