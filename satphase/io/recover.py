"""Salvage a damaged bag: read as far as readable, write a clean, indexed ROS 2 MCAP."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from satphase.core.progress import ProgressCallback, batched_progress
from satphase.io.limits import DEFAULT_LIMITS, ReadLimits
from satphase.io.reader import open_bag
from satphase.io.storage_mcap import ROSBAG2_METADATA_NAME
from satphase.io.writer import BagWriter, bag_input_paths, check_output_path

__all__ = ['RecoverReport', 'recover_bag']


@dataclass(frozen=True)
class RecoverReport:
    """``messages_saved``: messages written to the clean bag; ``damage``: what was lost
    (None if the input was clean)."""

    messages_saved: int
    damage: str | None


def recover_bag(in_path: str | os.PathLike[str], out_path: str | os.PathLike[str],
                overwrite: bool = False, *, limits: ReadLimits = DEFAULT_LIMITS,
                progress: ProgressCallback | None = None
                ) -> RecoverReport:
    """Copy every readable message of ``in_path`` to ``out_path`` (same topics, schemas,
    channel metadata, metadata records, log/publish times and sequence numbers), in
    log-time order, as a complete MCAP with summary and indexes. A compressed rosbag2 bag
    is written decompressed (without its ``rosbag2`` record, which would say otherwise).

    OUT is never a file of the input (nor its folder or ``metadata.yaml``), even with
    ``overwrite``, and is written transactionally: after a failure nothing is under its name.
    ``limits``: the resource limits of reading the input. ``progress``: called once per
    batch of messages, stage ``'recover'``."""
    src, dst = Path(in_path), Path(out_path)
    reader = open_bag(src, limits=limits)
    check_output_path(dst, bag_input_paths(reader.path, reader.files))
    writer = BagWriter(dst, overwrite=overwrite, flush_interval_s=None, atomic=True)
    ok = False
    try:
        ids: dict[str, int] = {}

        def channel_id(topic: str) -> int:
            cid = ids.get(topic)
            if cid is None:
                info = reader.channels[topic]
                cid = writer.add_topic(topic, info.type_name, info.schema_data,
                                       schema_encoding=info.schema_encoding,
                                       message_encoding=info.message_encoding,
                                       metadata=info.metadata)
                ids[topic] = cid
            return cid

        for topic in reader.channels:
            channel_id(topic)
        for name, record in reader.metadata.items():
            if name == ROSBAG2_METADATA_NAME and reader.compression_mode:
                continue  # it says the payloads are compressed: no longer true here
            writer.add_metadata(name, record)
        saved = 0
        counts = reader.message_counts
        for info, log_time, pub_time, seq, data in batched_progress(
                reader.raw_messages(), progress, 'recover',
                total=sum(counts.values()) if counts else None):
            if not info.topic:
                continue  # a message whose channel record was lost
            writer.write_raw(channel_id(info.topic), log_time, pub_time, seq, data)
            saved += 1
        writer.close()
        ok = True
        return RecoverReport(saved, reader.damage)
    finally:
        if not ok:
            writer.discard()
