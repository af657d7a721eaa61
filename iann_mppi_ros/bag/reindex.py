"""``reindex``: rebuild a bag from the records still readable in its MCAP file.

A killed writer leaves an MCAP file without footer, summary or index, and no metadata.yaml;
a damaged disk or copy leaves a chunk whose CRC no longer matches. The file is walked record
by record: every chunk whose CRC checks is kept; a damaged one (bad CRC, a length running past
the end, garbage) is skipped and reading resumes at the next chunk that checks, so one bad
chunk costs only its own messages. Schemas and channels come from the chunks and, in a
complete file, from the summary (which repeats them all). A valid bag is rewritten from what
was found: new MCAP file and metadata.yaml, the old ones kept as ``<name>.bak`` (``.bak1``,
... if taken: a backup is never overwritten) unless ``keep_backup=False``. A complete,
undamaged bag comes out equivalent.
"""

from __future__ import annotations

import io
import mmap
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import breakup_chunk

from iann_mppi_ros.bag.metadata import METADATA_FILE, BagError, read_metadata
from iann_mppi_ros.bag.qos import parse_qos_profiles
from iann_mppi_ros.bag.reader import MCAP_MAGIC
from iann_mppi_ros.bag.writer import BagWriter

_HEADER = 9  # opcode (1 byte) + record length (8 bytes, little endian)
_FOOTER_LENGTH = 20  # summary start (8 bytes), summary offset start (8), summary CRC (4)
_OPCODES = frozenset(int(op) for op in Opcode)


@dataclass(frozen=True)
class ReindexResult:
    mcap_path: Path
    message_count: int
    topic_count: int
    complete: bool  # the old file was readable to its footer, with nothing skipped
    stopped_at: str  # why reading stopped before the footer ("" when it reached it)
    skipped: list[str] = field(default_factory=list)  # damaged byte ranges left out
    backups: list[Path] = field(default_factory=list)  # where the old files went


class _Damage(Exception):
    """A record that cannot be read at this offset."""


@dataclass
class _Found:
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    footer: bool = False
    stopped_at: str = ""

    def add(self, record: object) -> None:
        if isinstance(record, Schema):
            self.schemas[record.id] = record
        elif isinstance(record, Channel):
            self.channels[record.id] = record
        elif isinstance(record, Message):
            self.messages.append(record)


def _record_at(data: mmap.mmap | bytes, pos: int) -> tuple[int, list[object], int]:
    """``(opcode, records, next offset)`` of the record at ``pos`` (a chunk gives its inner
    records, CRC-checked); _Damage when it is not a whole, valid record."""
    if pos + _HEADER > len(data):
        raise _Damage("the file ends inside a record header")
    opcode = data[pos]
    length = int.from_bytes(data[pos + 1: pos + _HEADER], "little")
    end = pos + _HEADER + length
    if opcode not in _OPCODES:
        raise _Damage(f"unknown record type 0x{opcode:02x}")
    if end > len(data):
        raise _Damage(f"a record of {length} bytes runs past the end of the file")
    stream = ReadDataStream(io.BytesIO(data[pos + _HEADER: end]))
    try:
        if opcode == Opcode.CHUNK:
            chunk = Chunk.read(stream)
            if stream.count != length:
                raise _Damage("chunk fields do not add up to its record length")
            return opcode, list(breakup_chunk(chunk, validate_crc=True)), end
        if opcode == Opcode.SCHEMA:
            return opcode, [Schema.read(stream)], end
        if opcode == Opcode.CHANNEL:
            return opcode, [Channel.read(stream)], end
        if opcode == Opcode.MESSAGE:
            return opcode, [Message.read(stream, length)], end
    except _Damage:
        raise
    except Exception as err:  # noqa: BLE001 - CRC, EOF, UTF-8, struct: the record is damaged
        raise _Damage(str(err).splitlines()[0] if str(err) else type(err).__name__) from None
    return opcode, [], end  # indexes, statistics, metadata: rebuilt by the writer


def _next_chunk(data: mmap.mmap | bytes, start: int) -> int | None:
    """Offset of the first chunk at or after ``start`` that reads and checks, else None."""
    pos = data.find(bytes([Opcode.CHUNK]), start)
    while pos != -1:
        try:
            _record_at(data, pos)
            return pos
        except _Damage:
            pos = data.find(bytes([Opcode.CHUNK]), pos + 1)
    return None


def _summary_records(data: mmap.mmap | bytes) -> list[object]:
    """Schemas and channels of the summary section, found from the footer (when the file
    has one): they survive a damaged chunk that held the only copy in the data section."""
    footer_at = len(data) - len(MCAP_MAGIC) - _HEADER - _FOOTER_LENGTH
    if footer_at < len(MCAP_MAGIC) or data[len(data) - len(MCAP_MAGIC):] != MCAP_MAGIC:
        return []
    if data[footer_at] != Opcode.FOOTER:
        return []
    pos = int.from_bytes(data[footer_at + _HEADER: footer_at + _HEADER + 8], "little")
    records: list[object] = []
    while len(MCAP_MAGIC) <= pos < footer_at:
        try:
            _, found, pos = _record_at(data, pos)
        except _Damage:
            break
        records += found
    return records


def _scan(data: mmap.mmap | bytes) -> _Found:
    found = _Found()
    pos = len(MCAP_MAGIC)
    while pos < len(data):
        try:
            opcode, records, after = _record_at(data, pos)
        except _Damage as damage:
            resume = _next_chunk(data, pos + 1)
            if resume is None:  # nothing readable after it: cut here, or damage to the end
                found.stopped_at = f"byte {pos}: {damage}"
                for record in _summary_records(data):
                    found.add(record)
                return found
            found.skipped.append(f"bytes {pos}-{resume}: {damage}")
            pos = resume
            continue
        for record in records:
            found.add(record)
        if opcode == Opcode.FOOTER:
            found.footer = True
            return found
        pos = after
    found.stopped_at = "the file ends before its footer (writer stopped?)"
    return found


def _free_backup_name(path: Path) -> Path:
    candidate, n = path.with_name(path.name + ".bak"), 0
    while candidate.exists():
        n += 1
        candidate = path.with_name(f"{path.name}.bak{n}")
    return candidate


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


def reindex(path: str | Path, *, keep_backup: bool = True) -> ReindexResult:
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
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
            found = _scan(data)

    # A fresh hidden folder beside the bag: nothing that exists is touched until the end.
    work = Path(tempfile.mkdtemp(prefix=f".{directory.name}.reindex-", dir=directory.parent))
    try:
        writer = BagWriter(work, mcap_name=source.name)
        known = set()
        for channel in found.channels.values():
            schema = found.schemas.get(channel.schema_id)
            if schema is None:
                continue  # a channel whose schema was lost cannot be decoded: drop it
            writer.add_channel(
                channel.topic, schema.name, schema.encoding, schema.data, channel.metadata,
                parse_qos_profiles(channel.metadata.get("offered_qos_profiles")),
            )
            known.add(channel.id)
        # Stable sort: same-time messages keep their file order.
        for message in sorted(found.messages, key=lambda m: m.log_time):
            if message.channel_id in known:
                writer.write(found.channels[message.channel_id].topic, message.data,
                             message.log_time, message.publish_time, message.sequence)
        info = writer.close()
        backups = []
        if keep_backup:
            for old in (source, directory / METADATA_FILE):
                if old.exists():
                    backup = _free_backup_name(old)
                    os.replace(old, backup)
                    backups.append(backup)
        os.replace(work / source.name, source)
        os.replace(work / METADATA_FILE, directory / METADATA_FILE)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    complete = found.footer and not found.skipped
    return ReindexResult(source, info.message_count, len(info.topics), complete,
                         found.stopped_at, found.skipped, backups)
