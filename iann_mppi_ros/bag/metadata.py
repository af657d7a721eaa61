"""``metadata.yaml`` of a rosbag2 bag directory (format version 9, as ROS 2 Jazzy writes it).

The same document, without its ``rosbag2_bagfile_information`` wrapper, goes into the MCAP
file as the metadata record ``rosbag2`` / ``serialized_metadata``: rosbag2's MCAP plugin reads
the bag version from it to decode the channels' QoS strings.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from iann_mppi_ros.bag.qos import QosSpec, parse_qos_profiles, qos_list
from iann_mppi_ros.bag.yaml_emit import dump_yaml
from iann_mppi_ros.core.errors import first_line

METADATA_FILE = "metadata.yaml"
METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
STORAGE_ID = "mcap"
MCAP_METADATA_NAME = "rosbag2"
MCAP_METADATA_KEY = "serialized_metadata"


class BagError(Exception):
    """A bag cannot be read or written; the message is one line meant for users."""


@dataclass
class TopicInfo:
    name: str
    type: str
    offered_qos_profiles: list[QosSpec] = field(default_factory=list)
    type_description_hash: str = ""
    serialization_format: str = "cdr"
    message_count: int = 0


@dataclass
class FileInfo:
    path: str
    starting_time_ns: int
    duration_ns: int
    message_count: int


@dataclass
class BagInfo:
    topics: list[TopicInfo]
    relative_file_paths: list[str]
    files: list[FileInfo]
    starting_time_ns: int = 0
    duration_ns: int = 0
    message_count: int = 0
    version: int = METADATA_VERSION
    storage_identifier: str = STORAGE_ID
    compression_format: str = ""
    compression_mode: str = ""
    custom_data: dict[str, str] = field(default_factory=dict)
    ros_distro: str = ROS_DISTRO

    @property
    def end_time_ns(self) -> int:
        return self.starting_time_ns + self.duration_ns

    def topic(self, name: str) -> TopicInfo | None:
        return next((t for t in self.topics if t.name == name), None)


def metadata_dict(info: BagInfo) -> dict[str, Any]:
    """The bag metadata mapping, keys in rosbag2's order."""
    return {
        "version": info.version,
        "storage_identifier": info.storage_identifier,
        "duration": {"nanoseconds": info.duration_ns},
        "starting_time": {"nanoseconds_since_epoch": info.starting_time_ns},
        "message_count": info.message_count,
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": t.name,
                    "type": t.type,
                    "serialization_format": t.serialization_format,
                    "offered_qos_profiles": qos_list(t.offered_qos_profiles),
                    "type_description_hash": t.type_description_hash,
                },
                "message_count": t.message_count,
            }
            for t in info.topics
        ],
        "compression_format": info.compression_format,
        "compression_mode": info.compression_mode,
        "relative_file_paths": list(info.relative_file_paths),
        "files": [
            {
                "path": f.path,
                "starting_time": {"nanoseconds_since_epoch": f.starting_time_ns},
                "duration": {"nanoseconds": f.duration_ns},
                "message_count": f.message_count,
            }
            for f in info.files
        ],
        # yaml-cpp encodes an empty map as null ("custom_data: ~"), as rosbag2's files show.
        "custom_data": dict(info.custom_data) or None,
        "ros_distro": info.ros_distro,
    }


def serialized_metadata(info: BagInfo) -> str:
    """The text of the MCAP ``rosbag2`` metadata record."""
    return dump_yaml(metadata_dict(info))


def metadata_yaml(info: BagInfo) -> str:
    """The text of ``metadata.yaml`` (no trailing newline, like rosbag2's)."""
    return dump_yaml({"rosbag2_bagfile_information": metadata_dict(info)})


def write_metadata(directory: Path, info: BagInfo) -> Path:
    """Write ``metadata.yaml`` atomically (a reader never sees half a file)."""
    path = Path(directory) / METADATA_FILE
    tmp = path.with_name(METADATA_FILE + ".tmp")
    tmp.write_text(metadata_yaml(info))
    tmp.replace(path)
    return path


def _nanos(node: Any, key: str) -> int:
    value = node[key]
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"{key} must be an integer")
    return value


def info_from_dict(body: Any) -> BagInfo:
    """Parse the inner mapping (versions 4 to 9). Raises BagError naming what is wrong."""
    try:
        version = int(body["version"])
        if version > METADATA_VERSION:
            raise BagError(f"bag metadata version {version} is newer than supported (9)")
        topics = []
        for entry in body.get("topics_with_message_count") or []:
            meta = entry["topic_metadata"]
            topics.append(TopicInfo(
                name=str(meta["name"]),
                type=str(meta["type"]),
                serialization_format=str(meta.get("serialization_format", "cdr")),
                offered_qos_profiles=parse_qos_profiles(meta.get("offered_qos_profiles")),
                type_description_hash=str(meta.get("type_description_hash") or ""),
                message_count=int(entry["message_count"]),
            ))
        files = [
            FileInfo(
                path=str(f["path"]),
                starting_time_ns=_nanos(f["starting_time"], "nanoseconds_since_epoch"),
                duration_ns=_nanos(f["duration"], "nanoseconds"),
                message_count=int(f["message_count"]),
            )
            for f in body.get("files") or []
        ]
        return BagInfo(
            topics=topics,
            relative_file_paths=[str(p) for p in body["relative_file_paths"]],
            files=files,
            starting_time_ns=_nanos(body["starting_time"], "nanoseconds_since_epoch"),
            duration_ns=_nanos(body["duration"], "nanoseconds"),
            message_count=int(body["message_count"]),
            version=version,
            storage_identifier=str(body["storage_identifier"]),
            compression_format=str(body.get("compression_format") or ""),
            compression_mode=str(body.get("compression_mode") or ""),
            custom_data={str(k): str(v) for k, v in (body.get("custom_data") or {}).items()},
            ros_distro=str(body.get("ros_distro") or ""),
        )
    except KeyError as err:
        raise BagError(f"bag metadata lacks the key {err}") from None
    except (TypeError, ValueError, AttributeError) as err:
        raise BagError(f"bag metadata is malformed: {err}") from None


def read_metadata(directory: Path) -> BagInfo:
    path = Path(directory) / METADATA_FILE
    try:
        document = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise BagError(
            f"{directory} has no {METADATA_FILE} (recorder killed? run "
            f"`iann-mppi bag reindex {directory}`)") from None
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
        reason = first_line(err)
        raise BagError(f"cannot read {path}: {reason}") from None
    if not isinstance(document, dict) or "rosbag2_bagfile_information" not in document:
        raise BagError(f"{path} is not rosbag2 metadata (no rosbag2_bagfile_information)")
    return info_from_dict(document["rosbag2_bagfile_information"])
