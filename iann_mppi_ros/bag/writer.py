"""Writes a rosbag2-compatible bag directory: ``<dir>/<dir name>_0.mcap`` + ``metadata.yaml``.

MCAP layout as rosbag2's MCAP storage plugin (Jazzy) writes it: profile ``ros2``; one schema
per message type (name ``pkg/msg/Type``, encoding ``ros2msg``, the concatenated definition of
:mod:`iann_mppi_ros.bag.msgdefs`); one channel per topic (message encoding ``cdr``, metadata
``offered_qos_profiles`` = QoS YAML string and ``topic_type_hash`` = RIHS01 hash); messages
with log time = receive time and publish time = send time [ns since epoch]; chunked,
uncompressed (rosbag2's default), with message indexes and a summary; and before the summary a
metadata record ``rosbag2`` holding the bag metadata.

Crash safety: chunks sit in memory until they are finalized. :meth:`BagWriter.flush` closes the
open chunk and hands everything to the OS, so after a SIGKILL the file holds every message up
to the last flush; ``iann-mppi bag reindex`` rebuilds the index and metadata from it.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from mcap.writer import CompressionType, Writer

import iann_mppi_ros.bag.msgdefs as msgdefs
from iann_mppi_ros.bag.metadata import (
    MCAP_METADATA_KEY,
    MCAP_METADATA_NAME,
    BagError,
    BagInfo,
    FileInfo,
    TopicInfo,
    serialized_metadata,
    write_metadata,
)
from iann_mppi_ros.bag.qos import QosSpec, dump_qos_profiles
from iann_mppi_ros.output_path import claim_output

PROFILE = "ros2"
MESSAGE_ENCODING = "cdr"
# rosbag2's MCAP writer default chunk size (mcap::DefaultChunkSize).
DEFAULT_CHUNK_SIZE = 768 * 1024
LIBRARY = "iann_mppi_ros bag writer (mcap python)"
# What a bag folder holds (reindex backups included): all that --force may replace.
BAG_FILES = ("metadata.yaml", "metadata.yaml.bak*", "*.mcap", "*.mcap.bak*")


@dataclass
class _Topic:
    info: TopicInfo
    channel_id: int


class BagWriter:
    """One bag directory. Not thread-safe: call it from one thread (an executor's callbacks)."""

    def __init__(
        self,
        directory: str | Path,
        *,
        overwrite: bool = False,
        inputs: Iterable[str | Path] = (),
        mcap_name: str | None = None,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        custom_data: Mapping[str, str] | None = None,
    ) -> None:
        # The package's one output-path policy: an existing path only with overwrite (the
        # commands' --force), and then only a folder that holds nothing but bag files.
        self.directory = claim_output(directory, kind="directory", force=overwrite,
                                      inputs=inputs, replaceable=BAG_FILES)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.mcap_name = mcap_name or f"{self.directory.name}_0.mcap"
        self.mcap_path = self.directory / self.mcap_name
        self.custom_data = dict(custom_data or {})
        self._stream = self.mcap_path.open("wb")
        self._mcap = Writer(self._stream, chunk_size=chunk_size,
                            compression=CompressionType.NONE)
        self._mcap.start(profile=PROFILE, library=LIBRARY)
        self._stream.flush()  # a file killed before its first chunk still reads as MCAP
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, _Topic] = {}
        self._first_ns: int | None = None
        self._last_ns = 0
        self._count = 0
        self._unflushed = 0
        self.closed = False

    # -- topics ----------------------------------------------------------------------------
    def add_topic(
        self,
        name: str,
        type_name: str,
        offered_qos_profiles: Sequence[QosSpec] = (),
        type_hash: str | None = None,
        definition: msgdefs.MessageDefinition | None = None,
    ) -> None:
        """Register a topic; the schema comes from the installed interface files unless given."""
        if name in self._topics:
            return
        if definition is None:
            definition = msgdefs.message_definition(type_name)
        if type_hash is None:
            type_hash = msgdefs.type_hash(type_name)
        self.add_channel(
            name, type_name, definition.encoding, definition.text.encode(),
            {"offered_qos_profiles": dump_qos_profiles(list(offered_qos_profiles)),
             "topic_type_hash": type_hash},
            list(offered_qos_profiles),
        )

    def add_channel(
        self,
        name: str,
        type_name: str,
        schema_encoding: str,
        schema_data: bytes,
        channel_metadata: Mapping[str, str],
        offered_qos_profiles: Sequence[QosSpec] = (),
    ) -> None:
        """Register a topic with an explicit schema and channel metadata (used by reindex)."""
        if name in self._topics:
            return
        schema_id = self._schemas.get(type_name)
        if schema_id is None:
            schema_id = self._mcap.register_schema(type_name, schema_encoding, schema_data)
            self._schemas[type_name] = schema_id
        channel_id = self._mcap.register_channel(name, MESSAGE_ENCODING, schema_id,
                                                 dict(channel_metadata))
        info = TopicInfo(
            name=name,
            type=type_name,
            offered_qos_profiles=list(offered_qos_profiles),
            type_description_hash=channel_metadata.get("topic_type_hash", ""),
        )
        self._topics[name] = _Topic(info, channel_id)

    @property
    def topics(self) -> list[TopicInfo]:
        return [t.info for t in self._topics.values()]

    # -- messages --------------------------------------------------------------------------
    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None, sequence: int = 0) -> None:
        entry = self._topics.get(topic)
        if entry is None:
            raise BagError(f"topic '{topic}' was not added to the bag")
        self._mcap.add_message(
            entry.channel_id,
            log_time=log_time_ns,
            data=bytes(data),
            publish_time=log_time_ns if publish_time_ns is None else publish_time_ns,
            sequence=sequence & 0xFFFFFFFF,
        )
        entry.info.message_count += 1
        self._count += 1
        self._unflushed += 1
        self._first_ns = log_time_ns if self._first_ns is None else min(self._first_ns,
                                                                         log_time_ns)
        self._last_ns = max(self._last_ns, log_time_ns)

    @property
    def message_count(self) -> int:
        return self._count

    def flush(self) -> None:
        """Finalize the open chunk and push all bytes to the OS (survives SIGKILL)."""
        if self._unflushed:
            self._mcap.flush()
            self._unflushed = 0

    # -- closing ---------------------------------------------------------------------------
    def info(self) -> BagInfo:
        start = self._first_ns or 0
        duration = self._last_ns - start if self._count else 0
        return BagInfo(
            topics=[TopicInfo(**vars(t)) for t in self.topics],
            relative_file_paths=[self.mcap_name],
            files=[FileInfo(self.mcap_name, start, duration, self._count)],
            starting_time_ns=start,
            duration_ns=duration,
            message_count=self._count,
            custom_data=dict(self.custom_data),
        )

    def close(self) -> BagInfo:
        """Finish the MCAP file (metadata record, indexes, summary) and write metadata.yaml."""
        info = self.info()
        if self.closed:
            return info
        self.closed = True
        self._mcap.flush()
        self._mcap.add_metadata(MCAP_METADATA_NAME, {MCAP_METADATA_KEY: serialized_metadata(info)})
        self._mcap.finish()
        self._stream.close()
        write_metadata(self.directory, info)
        return info

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
