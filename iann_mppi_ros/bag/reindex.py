"""``reindex``: rebuild a bag whose writer died (SIGKILL, power loss) from its readable records.

A killed writer leaves an MCAP file without footer, summary or index, and no metadata.yaml.
Every chunk flushed before the kill is intact, so the file is read sequentially record by
record up to the first unreadable one (the cut), and a valid bag is rewritten from the
schemas, channels (with their QoS/type-hash metadata) and messages found: new MCAP file
(atomically replacing the old one), metadata.yaml. A complete bag comes out equivalent.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

from iann_mppi_ros.bag.metadata import METADATA_FILE, BagError, read_metadata
from iann_mppi_ros.bag.qos import parse_qos_profiles
from iann_mppi_ros.bag.reader import MCAP_MAGIC
from iann_mppi_ros.bag.writer import BagWriter


@dataclass(frozen=True)
class ReindexResult:
    mcap_path: Path
    message_count: int
    topic_count: int
    complete: bool  # the old file was readable to its footer
    stopped_at: str  # why reading stopped early ("" when complete)


def _find_mcap(directory: Path) -> Path:
    try:
        names = read_metadata(directory).relative_file_paths
        candidates = [directory / Path(n).name for n in names]
        candidates = [c for c in candidates if c.is_file()]
    except BagError:
        candidates = []
    if not candidates:
        candidates = sorted(p for p in directory.glob("*.mcap") if p.is_file())
    if not candidates:
        raise BagError(f"no .mcap file in {directory}")
    if len(candidates) > 1:
        raise BagError(f"{directory} holds {len(candidates)} .mcap files; reindex supports one")
    return candidates[0]


def reindex(path: str | Path, *, keep_backup: bool = False) -> ReindexResult:
    """Recover the bag at ``path`` (its directory, or the .mcap file inside it)."""
    path = Path(path)
    directory = path.parent if path.is_file() else path
    if not directory.is_dir():
        raise BagError(f"no bag at {path}")
    source = path if path.is_file() else _find_mcap(directory)
    with source.open("rb") as f:
        head = f.read(len(MCAP_MAGIC))
    if not head:
        raise BagError(f"{source} is empty: the recorder wrote nothing before it stopped")
    if head != MCAP_MAGIC:
        raise BagError(f"{source} is not an MCAP file (bad magic)")

    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    complete, stopped_at = False, ""
    with source.open("rb") as f:
        try:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    messages.append(record)
            complete = True
        except Exception as err:  # noqa: BLE001 - any damage ends the readable prefix
            stopped_at = str(err).splitlines()[0] if str(err) else type(err).__name__

    work = directory.parent / f".{directory.name}.reindex"
    if work.exists():
        shutil.rmtree(work)
    writer = BagWriter(work, mcap_name=source.name)
    try:
        known = set()
        for channel in channels.values():
            schema = schemas.get(channel.schema_id)
            if schema is None:
                continue  # a channel whose schema was lost cannot be decoded: drop it
            writer.add_channel(
                channel.topic, schema.name, schema.encoding, schema.data, channel.metadata,
                parse_qos_profiles(channel.metadata.get("offered_qos_profiles")),
            )
            known.add(channel.id)
        # Stable sort: same-time messages keep their file order.
        for message in sorted(messages, key=lambda m: m.log_time):
            if message.channel_id in known:
                writer.write(channels[message.channel_id].topic, message.data,
                             message.log_time, message.publish_time, message.sequence)
        info = writer.close()
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    if keep_backup:
        shutil.copy2(source, source.with_name(source.name + ".bak"))
    (work / source.name).replace(source)
    (work / METADATA_FILE).replace(directory / METADATA_FILE)
    shutil.rmtree(work, ignore_errors=True)
    return ReindexResult(source, info.message_count, len(info.topics), complete, stopped_at)
