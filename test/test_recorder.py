"""``satphase record`` as a real process: discovery, raw bytes, clean close, kill -9 safety."""

from __future__ import annotations

import signal
import time
import warnings
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Vector3Stamped
from std_msgs.msg import String

from satphase.io.messages import (TOPIC_INTERNAL_MOMENTUM, TOPIC_LOOP_PHASE, TYPE_DIAGNOSTIC_ARRAY,
                                  TYPE_VECTOR3_STAMPED, decode_diagnostic_array,
                                  decode_vector3_stamped, encode_diagnostic_array,
                                  encode_vector3_stamped)
from satphase.io.reader import open_bag
from satphase.io.recover import recover_bag

import node_helpers as nh


def recorder(domain: int, tmp_path: Path, out: Path, *extra: str) -> nh.Proc:
    return nh.Proc([nh.PYTHON, '-m', 'satphase.nodes.recorder', '-o', str(out), *extra],
                   domain, tmp_path / 'recorder.log')


def read_rosbags(path: Path) -> list[tuple[str, int, object]]:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with AnyReader([path], default_typestore=get_typestore(Stores.EMPTY)) as reader:
        return [(c.topic, t, reader.deserialize(raw, c.msgtype))
                for c, t, raw in reader.messages()]


def read_mcap_ros2(path: Path) -> list[tuple[str, int, object]]:
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', DeprecationWarning)
        from mcap_ros2.reader import read_ros2_messages
    return [(m.channel.topic, m.log_time_ns, m.ros_msg) for m in read_ros2_messages(str(path))]


def test_records_discovered_topics_and_closes_on_sigint(tmp_path):
    domain = nh.new_domain_id()
    out = tmp_path / 'rec.mcap'
    graph = nh.Graph(domain)
    # A latched loop-phase message published before the recorder exists.
    loop_pub = graph.publisher(TOPIC_LOOP_PHASE, DiagnosticArray, nh.reliable(10, True))
    loop_pub.publish(encode_diagnostic_array(42, '', []))
    momentum = graph.publisher(TOPIC_INTERNAL_MOMENTUM, Vector3Stamped)
    other = graph.publisher('/not_satphase', String)
    proc = recorder(domain, tmp_path, out, '--poll', '0.2')
    try:
        graph.wait_for_subscribers(momentum)
        graph.wait_for_subscribers(loop_pub)
        time.sleep(0.3)
        for k in range(100):
            momentum.publish(encode_vector3_stamped(k, 'body', (float(k), 0.5, -0.25)))
            other.publish(String(data='ignored'))
        # A late publisher of a type satphase.io does not know (schema from the .msg files).
        late = graph.publisher('/satphase/late_note', String)
        graph.wait_for_subscribers(late, timeout=10)
        time.sleep(0.3)
        for k in range(10):
            late.publish(String(data=f'note {k}'))
        time.sleep(0.5)
        proc.popen.send_signal(signal.SIGINT)
        assert proc.wait(timeout=15) == 0, proc.output()
    finally:
        proc.kill()
        graph.close()
    with open_bag(out) as reader:
        assert reader.damage is None
        topics = reader.topics
        msgs = list(reader.messages())
    assert topics == {TOPIC_INTERNAL_MOMENTUM: TYPE_VECTOR3_STAMPED,
                      TOPIC_LOOP_PHASE: TYPE_DIAGNOSTIC_ARRAY,
                      '/satphase/late_note': 'std_msgs/msg/String'}
    got = [decode_vector3_stamped(m.data) for m in msgs if m.topic == TOPIC_INTERNAL_MOMENTUM]
    assert got == [(k, 'body', (float(k), 0.5, -0.25)) for k in range(100)]
    assert [decode_diagnostic_array(m.data) for m in msgs
            if m.topic == TOPIC_LOOP_PHASE] == [(42, '', [])]
    for reader_msgs in (read_rosbags(out), read_mcap_ros2(out)):
        notes = [m.data for t, _, m in reader_msgs if t == '/satphase/late_note']
        assert notes == [f'note {k}' for k in range(10)]
        vectors = [m.vector.x for t, _, m in reader_msgs if t == TOPIC_INTERNAL_MOMENTUM]
        assert vectors == [float(k) for k in range(100)]


def test_kill9_loses_at_most_about_a_second(tmp_path):
    domain = nh.new_domain_id()
    out = tmp_path / 'crash.mcap'
    graph = nh.Graph(domain)
    pub = graph.publisher(TOPIC_INTERNAL_MOMENTUM, Vector3Stamped)
    proc = recorder(domain, tmp_path, out, '--poll', '0.2')
    sent: list[tuple[float, int]] = []
    try:
        graph.wait_for_subscribers(pub)
        time.sleep(0.3)
        t0 = time.monotonic()
        k = 0
        while time.monotonic() - t0 < 3.0:
            pub.publish(encode_vector3_stamped(k, 'body', (float(k), 0.0, 0.0)))
            sent.append((time.monotonic(), k))
            k += 1
            time.sleep(0.005)
        t_kill = time.monotonic()
        proc.popen.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        proc.kill()
        graph.close()
    fixed = tmp_path / 'fixed.mcap'
    report = recover_bag(out, fixed)
    with open_bag(fixed) as reader:
        stamps = [decode_vector3_stamped(m.data)[0] for m in reader.messages()]
    assert stamps == list(range(len(stamps)))           # in order, none missing before the end
    must_have = [k for t, k in sent if t < t_kill - 1.0]
    assert len(stamps) >= len(must_have), (len(stamps), len(must_have), len(sent))
    assert report.messages_saved == len(stamps)
    assert len(read_rosbags(fixed)) == len(stamps)
    assert len(read_mcap_ros2(fixed)) == len(stamps)


def test_duration_stops_by_itself_and_rotation(tmp_path):
    domain = nh.new_domain_id()
    out = tmp_path / 'rot.mcap'
    graph = nh.Graph(domain)
    pub = graph.publisher(TOPIC_INTERNAL_MOMENTUM, Vector3Stamped)
    # The duration counts from the recorder's start, discovery included: 5 s leaves several
    # 0.5 s files of messages even on a loaded machine (2.5 s once left one).
    proc = recorder(domain, tmp_path, out, '--duration', '5', '--max-duration', '0.5',
                    '--poll', '0.2', TOPIC_INTERNAL_MOMENTUM)
    n = 0
    try:
        graph.wait_for_subscribers(pub)
        time.sleep(0.3)
        while proc.returncode is None and n < 5000:
            pub.publish(encode_vector3_stamped(n, 'body', (float(n), 0.0, 0.0)))
            n += 1
            time.sleep(0.002)
        assert proc.wait(timeout=15) == 0, proc.output()
    finally:
        proc.kill()
        graph.close()
    files = sorted(tmp_path.glob('rot_*.mcap'), key=lambda p: int(p.stem.split('_')[1]))
    assert len(files) >= 2
    stamps = []
    for path in files:
        with open_bag(path) as reader:
            assert reader.damage is None
            stamps += [decode_vector3_stamped(m.data)[0] for m in reader.messages()]
    assert stamps == list(range(len(stamps))) and len(stamps) > 100
