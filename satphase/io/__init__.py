"""MCAP (ROS 2 profile) reading, writing and recovery; CDR codecs for satphase's topics."""

__all__: list[str] = []
