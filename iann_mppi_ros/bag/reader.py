"""Reading bags: raw messages (CDR bytes) through the ``mcap`` reader, decoded ones through
``rosbags``. Every failure surfaces as one :class:`BagError` line naming the file and cause."""

from __future__ import annotations

import io
import os
import warnings
from collections.abc import Collection, Iterator
from dataclasses import dataclass
from pathlib import Path, PurePath
from typing import Any

import yaml
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Schema

from iann_mppi_ros.bag.metadata import (
    MCAP_METADATA_KEY,
    MCAP_METADATA_NAME,
    STORAGE_ID,
    BagError,
    BagInfo,
    FileInfo,
    TopicInfo,
    info_from_dict,
    read_metadata,
)
from iann_mppi_ros.bag.qos import parse_qos_profiles

MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass(frozen=True)
class RawMessage:
    topic: str
    type: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes


@dataclass(frozen=True)
class DecodedMessage:
    topic: str
    type: str
    log_time_ns: int
    msg: Any


class MissingTopicsWarning(UserWarning):
    """A topic filter named topics that the bag does not hold: nothing comes back for them."""


def warn_missing_topics(path: Path, present: Collection[str],
                        wanted: Collection[str] | None) -> list[str]:
    """The topics of ``wanted`` not in ``present``, sorted; a :class:`MissingTopicsWarning`
    naming them (and the bag) when there is any."""
    missing = sorted(set(wanted or ()) - set(present))
    if missing:
        warnings.warn(f"{path}: no {', '.join(missing)} in the bag; nothing read for "
                      f"{'it' if len(missing) == 1 else 'them'}", MissingTopicsWarning,
                      stacklevel=3)
    return missing


def _reason(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return text[0] if text else type(err).__name__


def check_mcap_file(path: Path) -> None:
    """Magic at both ends: a file without the closing magic lacks its footer (writer killed)."""
    try:
        size = path.stat().st_size
        with path.open("rb") as f:
            head = f.read(len(MCAP_MAGIC))
            if head != MCAP_MAGIC:
                raise BagError(f"{path} is not an MCAP file (bad magic)")
            f.seek(max(0, size - len(MCAP_MAGIC)))
            tail = f.read(len(MCAP_MAGIC))
    except FileNotFoundError:
        raise BagError(f"bag file {path} is missing") from None
    except OSError as err:
        raise BagError(f"cannot read {path}: {_reason(err)}") from None
    if size < 2 * len(MCAP_MAGIC) or tail != MCAP_MAGIC:
        raise BagError(
            f"{path} is truncated (no MCAP footer; recorder killed?): recover it with "
            f"`iann-mppi bag reindex {path.parent}`")


def _info_from_mcap(path: Path) -> BagInfo:
    """Bag metadata of a lone .mcap file: its rosbag2 record, else its summary."""
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        for record in reader.iter_metadata():
            if record.name == MCAP_METADATA_NAME and MCAP_METADATA_KEY in record.metadata:
                info = info_from_dict(yaml.safe_load(record.metadata[MCAP_METADATA_KEY]))
                info.relative_file_paths = [path.name]
                return info
    if summary is None or summary.statistics is None:
        raise BagError(f"{path} has no summary; run `iann-mppi bag reindex` on its folder")
    stats = summary.statistics
    topics = []
    for channel in summary.channels.values():
        schema = summary.schemas.get(channel.schema_id)
        topics.append(TopicInfo(
            name=channel.topic,
            type=schema.name if schema else "",
            offered_qos_profiles=parse_qos_profiles(channel.metadata.get("offered_qos_profiles")),
            type_description_hash=channel.metadata.get("topic_type_hash", ""),
            serialization_format=channel.message_encoding,
            message_count=stats.channel_message_counts.get(channel.id, 0),
        ))
    duration = stats.message_end_time - stats.message_start_time if stats.message_count else 0
    return BagInfo(
        topics=topics,
        relative_file_paths=[path.name],
        files=[FileInfo(path.name, stats.message_start_time, duration, stats.message_count)],
        starting_time_ns=stats.message_start_time,
        duration_ns=duration,
        message_count=stats.message_count,
        ros_distro="",
    )


class Bag:
    """An opened, checked bag: ``info`` (metadata) and ``messages()`` (raw, log time order)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if self.path.is_dir():
            self.info = read_metadata(self.path)
            if self.info.storage_identifier != STORAGE_ID:
                raise BagError(f"{self.path}: storage '{self.info.storage_identifier}' is not "
                               "supported (only mcap)")
            if self.info.compression_mode:
                raise BagError(f"{self.path}: compressed bags are not supported")
            self.files = [self.path / PurePath(p).name for p in self.info.relative_file_paths]
        elif self.path.is_file():
            self.files = [self.path]
        else:
            raise BagError(f"no bag at {self.path}")
        for file in self.files:
            check_mcap_file(file)
        try:
            if not self.path.is_dir():
                self.info = _info_from_mcap(self.path)
            self._summaries = [self._summary(f) for f in self.files]
        except BagError:
            raise
        except (McapError, OSError, ValueError, KeyError, EOFError, TypeError) as err:
            raise BagError(f"{self.path} is corrupt: {_reason(err)}") from None

    @staticmethod
    def _summary(path: Path) -> Any:
        with path.open("rb") as f:
            summary = make_reader(f).get_summary()
        if summary is None:
            raise BagError(f"{path} has no summary; run `iann-mppi bag reindex`")
        return summary

    @property
    def types(self) -> dict[str, str]:
        return {t.name: t.type for t in self.info.topics}

    def schemas(self) -> dict[str, tuple[Schema | None, Channel]]:
        """topic -> (schema, channel) as stored in the MCAP summary."""
        out: dict[str, tuple[Schema | None, Channel]] = {}
        for summary in self._summaries:
            for channel in summary.channels.values():
                out[channel.topic] = (summary.schemas.get(channel.schema_id), channel)
        return out

    def messages(self, topics: Collection[str] | None = None,
                 start_ns: int | None = None) -> Iterator[RawMessage]:
        """Raw messages of ``topics`` (all if None) from ``start_ns`` on, by log time. A topic
        the bag does not hold gives nothing, with a :class:`MissingTopicsWarning`."""
        wanted = None if topics is None else list(topics)
        if wanted is not None:
            warn_missing_topics(self.path, self.schemas(), wanted)
            if not wanted:
                return
        for file in self.files:
            try:
                with file.open("rb") as f:
                    reader = make_reader(io.BufferedReader(f), validate_crcs=True)
                    for schema, channel, message in reader.iter_messages(
                            topics=wanted, starting_at=start_ns, log_time_order=True):
                        yield RawMessage(
                            topic=channel.topic,
                            type=schema.name if schema else "",
                            log_time_ns=message.log_time,
                            publish_time_ns=message.publish_time,
                            data=message.data,
                        )
            except (McapError, OSError, ValueError, KeyError, EOFError, TypeError) as err:
                raise BagError(f"{file} is corrupt: {_reason(err)}") from None

    def size_bytes(self) -> int:
        return sum(os.path.getsize(f) for f in self.files if f.exists())


def open_bag(path: str | Path) -> Bag:
    return Bag(path)


def read_bag(path: str | Path, topics: Collection[str] | None = None) -> list[DecodedMessage]:
    """All messages of a bag directory (of ``topics`` only, when given), deserialized with the
    definitions stored in the bag (``rosbags.highlevel.AnyReader``; no ROS install or generated
    Python types needed). A topic of ``topics`` that the bag does not hold gives nothing, with a
    :class:`MissingTopicsWarning` naming it; ``topics=[]`` gives nothing."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    Bag(path)  # the same checks and messages as everywhere else first
    try:
        with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
            connections = [c for c in reader.connections if topics is None or c.topic in topics]
            if topics is not None:
                warn_missing_topics(path, {c.topic for c in reader.connections}, topics)
                if not connections:  # rosbags reads every connection when given none
                    return []
            return [
                DecodedMessage(c.topic, c.msgtype, t, reader.deserialize(raw, c.msgtype))
                for c, t, raw in reader.messages(connections=connections)
            ]
    except Exception as err:  # noqa: BLE001 - rosbags' many error types: damage or bad schema
        raise BagError(f"{path} is corrupt or undecodable: {_reason(err)}") from None
