"""The rosbags I/O floor of a replay: read and deserialize every message of a bag with
rosbags, and write each message's copy and three constant outputs per inertia sample with
rosbags' rosbag2 MCAP writer (what a replay must do, with the estimator replaced by
nothing). Imports rosbags and nothing of satphase, so that run as a process
(``python bench/rosbags_floor.py IN OUT_DIR``) it is the floor of a whole ``satphase
replay`` process, start-up included (``bench_replay.py`` times it both ways).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

__all__ = ['io_floor']


def io_floor(in_path: Path, out_dir: Path) -> tuple[float, int]:
    """Seconds to read+decode IN and encode+write the same outputs with rosbags."""
    store = get_typestore(Stores.ROS2_JAZZY)
    Quat = store.types['geometry_msgs/msg/QuaternionStamped']
    QuatBody = store.types['geometry_msgs/msg/Quaternion']
    Vec = store.types['geometry_msgs/msg/Vector3Stamped']
    VecBody = store.types['geometry_msgs/msg/Vector3']
    Header = store.types['std_msgs/msg/Header']
    Time = store.types['builtin_interfaces/msg/Time']
    start = time.perf_counter()
    samples = 0
    with AnyReader([in_path], default_typestore=store) as reader, \
            Writer(out_dir, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        out_channels = {}
        for conn in reader.connections:
            out_channels[conn.topic] = writer.add_connection(conn.topic, conn.msgtype,
                                                             typestore=store)
        att = writer.add_connection('/satphase/attitude', Quat.__msgtype__, typestore=store)
        mom = writer.add_connection('/satphase/body_momentum', Vec.__msgtype__, typestore=store)
        vel = writer.add_connection('/satphase/angular_velocity', Vec.__msgtype__,
                                    typestore=store)
        for conn, log_time, raw in reader.messages():
            msg: Any = store.deserialize_cdr(raw, conn.msgtype)
            writer.write(out_channels[conn.topic], log_time,
                         store.serialize_cdr(msg, conn.msgtype))
            if conn.topic != '/satphase/inertia':
                continue
            samples += 1
            stamp = msg.header.stamp
            header = Header(stamp=Time(sec=stamp.sec, nanosec=stamp.nanosec), frame_id='inertial')
            writer.write(att, log_time, store.serialize_cdr(
                Quat(header=header, quaternion=QuatBody(x=0.0, y=0.0, z=0.0, w=1.0)),
                Quat.__msgtype__))
            body = Header(stamp=Time(sec=stamp.sec, nanosec=stamp.nanosec), frame_id='body')
            for conn_out in (mom, vel):
                writer.write(conn_out, log_time, store.serialize_cdr(
                    Vec(header=body, vector=VecBody(x=0.1, y=0.2, z=0.3)), Vec.__msgtype__))
    return time.perf_counter() - start, samples


if __name__ == '__main__':
    io_floor(Path(sys.argv[1]), Path(sys.argv[2]))
