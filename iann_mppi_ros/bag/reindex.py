"""``reindex``: rebuild a bag from the records still readable in its MCAP file.

A killed writer leaves an MCAP file without footer, summary or index, and no metadata.yaml;
a damaged disk or copy leaves a chunk whose CRC no longer matches. The file is walked record
by record: every chunk whose CRC checks is kept whole. Inside a damaged uncompressed chunk
(its CRC does not match its records) only the damaged records are lost:

- one changed byte is located from the CRC itself (CRC-32 is linear: the difference between
  the stored and the computed CRC is the CRC of the error pattern, which is walked back to
  its position). If exactly one position and value explain it and the records then frame
  from start to end, every record but the one holding that byte is kept, byte-identical; a
  change in the chunk's CRC field costs nothing;
- otherwise (several bytes changed) the records are walked one by one, and each record is
  kept only if its framing is consistent: a chunk record type, a length within the chunk, a
  message on a known channel with a CDR encapsulation header, followed by the chunk's end or
  another plausible record. After a record that fails, the walk resynchronizes at the next
  byte where such a record starts. A message whose payload alone was changed passes these
  checks: in this case the messages kept are reported as unverified.

A chunk record whose own opcode or length field is damaged is framed from its other length
field. A compressed chunk that fails its CRC, or anything else that does not read, is skipped
and reading resumes at the next chunk that checks. Schemas and channels come from the chunks
and, in a complete file, from the summary (which repeats them all). A valid bag is rewritten
from what was found: new MCAP file and metadata.yaml, the old ones kept as ``<name>.bak``
(``.bak1``, ... if taken: a backup is never overwritten) unless ``keep_backup=False``. A complete,
undamaged bag comes out equivalent.
"""

from __future__ import annotations

import io
import mmap
import os
import shutil
import tempfile
import zlib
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
from iann_mppi_ros.core.errors import first_line

_HEADER = 9  # opcode (1 byte) + record length (8 bytes, little endian)
_FOOTER_LENGTH = 20  # summary start (8 bytes), summary offset start (8), summary CRC (4)
_OPCODES = frozenset(int(op) for op in Opcode)
_IN_CHUNK = frozenset((Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE))  # what a chunk holds
_MESSAGE_FIELDS = 22  # channel id (2), sequence (4), log time (8), publish time (8)
_CDR_HEADERS = (b"\x00\x01\x00\x00", b"\x00\x00\x00\x00")  # little / big endian CDR
_MAX_COMPRESSION_NAME = 16  # "", "zstd", "lz4": a longer name is a damaged field
_MAX_LOCATED_CHUNK = 16 << 20  # the CRC walk-back is one Python step per byte


def _crc_table() -> list[int]:
    table = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = (c >> 1) ^ 0xEDB88320 if c & 1 else c >> 1
        table.append(c)
    return table


_CRC_TABLE = _crc_table()  # zlib's CRC-32 (reflected, polynomial 0xEDB88320)
_BY_TOP_BYTE = {t >> 24: i for i, t in enumerate(_CRC_TABLE)}  # the top bytes are distinct
_SINGLE_BYTE = {_CRC_TABLE[e]: e for e in range(1, 256)}


def single_byte_errors(data: bytes, crc: int) -> list[tuple[int, int]]:
    """Every ``(position, xor)`` such that ``data`` with that one byte xor-ed has CRC-32
    ``crc``. The CRC difference is the register of the error byte after the zero bytes that
    follow it; one inverse zero-byte step per byte walks it back to each position."""
    syndrome = zlib.crc32(data) ^ crc
    found = []
    for back in range(len(data)):
        xor = _SINGLE_BYTE.get(syndrome)
        if xor is not None:
            found.append((len(data) - 1 - back, xor))
        low = _BY_TOP_BYTE[syndrome >> 24]
        syndrome = (((syndrome ^ _CRC_TABLE[low]) << 8) & 0xFFFFFFFF) | low
    return found


@dataclass(frozen=True)
class ReindexResult:
    mcap_path: Path
    message_count: int
    topic_count: int
    complete: bool  # the old file was readable to its footer, with nothing skipped
    stopped_at: str  # why reading stopped before the footer ("" when it reached it)
    skipped: list[str] = field(default_factory=list)  # damage met: what was left out, and why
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
    known_channels: set[int] = field(default_factory=set)  # ids of the summary's channels

    def add(self, record: object) -> None:
        # The first copy counts: the data section's (CRC-checked chunks) comes before the
        # summary's, which the walk reads too and which no CRC protects here.
        if isinstance(record, Schema):
            self.schemas.setdefault(record.id, record)
        elif isinstance(record, Channel):
            self.channels.setdefault(record.id, record)
        elif isinstance(record, Message):
            self.messages.append(record)


@dataclass(frozen=True)
class _Record:
    start: int  # offset of its opcode in the chunk's records
    end: int
    record: object  # Schema, Channel or Message; None for another record type


def _inner_record(records: bytes, pos: int) -> _Record:
    """The chunk record at ``pos`` of ``records`` (_Damage if it does not frame and parse)."""
    if pos + _HEADER > len(records):
        raise _Damage("the chunk ends inside a record header")
    opcode = records[pos]
    length = int.from_bytes(records[pos + 1: pos + _HEADER], "little")
    end = pos + _HEADER + length
    if end > len(records):
        raise _Damage(f"a record of {length} bytes runs past the end of its chunk")
    if opcode not in _IN_CHUNK:
        if opcode not in _OPCODES:
            raise _Damage(f"unknown record type 0x{opcode:02x}")
        return _Record(pos, end, None)
    stream = ReadDataStream(io.BytesIO(records[pos + _HEADER: end]))
    try:
        if opcode == Opcode.MESSAGE:
            if length < _MESSAGE_FIELDS:
                raise _Damage(f"a message record of {length} bytes")
            record: object = Message.read(stream, length)
        else:
            record = (Schema if opcode == Opcode.SCHEMA else Channel).read(stream)
            if stream.count != length:
                raise _Damage("record fields do not add up to its length")
    except _Damage:
        raise
    except Exception as err:  # noqa: BLE001 - EOF, UTF-8, struct: the record is damaged
        raise _Damage(first_line(err)) from None
    return _Record(pos, end, record)


def _frame_all(records: bytes) -> list[_Record]:
    """Every record of an intact chunk (_Damage at the first that does not read)."""
    out, pos = [], 0
    while pos < len(records):
        out.append(_inner_record(records, pos))
        pos = out[-1].end
    return out


def _plausible(records: bytes, pos: int, channels: set[int]) -> _Record | None:
    """The record at ``pos`` if its framing is consistent (see the module docstring)."""
    try:
        found = _inner_record(records, pos)
    except _Damage:
        return None
    if records[pos] not in _IN_CHUNK:
        return None
    if isinstance(found.record, Message) and (found.record.channel_id not in channels
                                              or found.record.data[:4] not in _CDR_HEADERS):
        return None
    if isinstance(found.record, Channel):
        channels.add(found.record.id)
    after = found.end
    if after < len(records):
        if after + _HEADER > len(records) or records[after] not in _IN_CHUNK:
            return None
        if after + _HEADER + int.from_bytes(records[after + 1: after + _HEADER],
                                            "little") > len(records):
            return None
    return found


def _walk(records: bytes, channels: set[int]) -> tuple[list[_Record], list[tuple[int, int]]]:
    """The plausible records of a damaged chunk, and the byte ranges between them left out."""
    kept: list[_Record] = []
    lost: list[tuple[int, int]] = []
    pos = 0
    while pos < len(records):
        found = _plausible(records, pos, channels)
        if found is not None:
            kept.append(found)
            pos = found.end
            continue
        resume = pos + 1
        while resume < len(records) and _plausible(records, resume, set(channels)) is None:
            resume += 1
        lost.append((pos, resume))
        pos = resume
    return kept, lost


def _salvage(records: bytes, crc: int, channels: set[int]) -> tuple[list[_Record], str]:
    """The records of an uncompressed chunk whose CRC does not match, and what was lost."""
    difference = zlib.crc32(records) ^ crc
    if sum(1 for shift in range(0, 32, 8) if (difference >> shift) & 0xFF) == 1:
        try:  # one byte of the stored CRC changed, the records are intact
            return _frame_all(records), "its CRC field is damaged; all of its records kept"
        except _Damage:
            pass
    explained = []
    if len(records) <= _MAX_LOCATED_CHUNK:
        for position, xor in single_byte_errors(records, crc):
            repaired = bytearray(records)
            repaired[position] ^= xor
            try:
                framed = _frame_all(bytes(repaired))
            except _Damage:
                continue
            explained.append((position, framed))
    if len(explained) == 1:
        position, framed = explained[0]
        hit = next(r for r in framed if r.start <= position < r.end)
        kept = [r for r in framed if r is not hit]
        # The kept records' bytes are the damaged chunk's own (only the lost one differed).
        kept = [_Record(r.start, r.end, _inner_record(records, r.start).record) for r in kept]
        kind = type(hit.record).__name__.lower() if hit.record is not None else "record"
        return kept, (f"byte {position} of its records changed: lost one {kind} record "
                      f"(bytes {hit.start}-{hit.end}), kept {len(kept)}")
    kept, lost = _walk(records, channels)
    ranges = ", ".join(f"{a}-{b}" for a, b in lost) or "none"
    return kept, (f"damage not located: kept {len(kept)} records whose framing checks "
                  f"(unverified), left out bytes {ranges} of its records")


def _chunk_at(data: mmap.mmap | bytes, pos: int, length: int,
              channels: set[int], salvage: bool) -> tuple[list[object], int, str]:
    """``(records, next offset, what was lost)`` of the chunk record at ``pos``. Framed from
    its record length or, when that does not lead to the next record, from its records'
    length field; with ``salvage`` a CRC mismatch of an uncompressed chunk costs only the
    damaged records (:func:`_salvage`), without it the chunk is _Damage."""
    fields = pos + _HEADER
    if fields + 32 > len(data):
        raise _Damage("the file ends inside a chunk header")
    crc = int.from_bytes(data[fields + 24: fields + 28], "little")
    name_length = int.from_bytes(data[fields + 28: fields + 32], "little")
    if name_length > _MAX_COMPRESSION_NAME:
        raise _Damage(f"a compression name of {name_length} bytes")
    name_end = fields + 32 + name_length
    records_at = name_end + 8
    if records_at > len(data):
        raise _Damage("the file ends inside a chunk header")
    try:
        compression = bytes(data[fields + 32: name_end]).decode()
    except UnicodeDecodeError:
        raise _Damage("a damaged compression name") from None
    stated = int.from_bytes(data[name_end: records_at], "little")
    outer = pos + _HEADER + length
    ends = [outer, records_at + stated]

    def leads_on(end: int) -> bool:  # the file's end, or a known record type next
        return records_at <= end <= len(data) and (end == len(data) or data[end] in _OPCODES)

    ends = [e for e in dict.fromkeys(ends) if leads_on(e)]
    if not ends:
        raise _Damage("chunk fields do not add up to its record length")
    if len(ends) > 1:  # one of the two length fields is damaged: the records are intact
        ends = [e for e in ends if zlib.crc32(data[records_at: e]) == crc] or ends[:1]
    end = ends[0]
    framing = "" if outer == records_at + stated else (
        f"its {'records' if end == outer else 'record'} length field is damaged (framed "
        "from the other one)")
    records = bytes(data[records_at: end])
    if compression:
        chunk = Chunk(compression=compression, data=records, message_end_time=0,
                      message_start_time=0, uncompressed_crc=crc,
                      uncompressed_size=int.from_bytes(data[fields + 16: fields + 24],
                                                       "little"))
        try:
            return list(breakup_chunk(chunk, validate_crc=True)), end, framing
        except Exception as err:  # noqa: BLE001 - CRC, codec: a compressed chunk is lost
            raise _Damage(first_line(err)) from None
    if crc == 0 or zlib.crc32(records) == crc:
        try:
            return [r.record for r in _frame_all(records) if r.record is not None], end, framing
        except _Damage:
            if not salvage:
                raise
    elif not salvage:
        raise _Damage("chunk CRC does not match its records")
    kept, note = _salvage(records, crc, channels)
    note = f"{framing}; {note}" if framing else note
    return [r.record for r in kept if r.record is not None], end, note


def _record_at(data: mmap.mmap | bytes, pos: int, channels: set[int] | None = None,
               ) -> tuple[int, list[object], int, str]:
    """``(opcode, records, next offset, what was lost)`` of the record at ``pos`` (a chunk
    gives its inner records; with ``channels``, the channel ids known so far, a damaged
    uncompressed chunk gives what :func:`_salvage` keeps, else a CRC mismatch is damage);
    _Damage when it is not a whole, valid record."""
    if pos + _HEADER > len(data):
        raise _Damage("the file ends inside a record header")
    opcode = data[pos]
    length = int.from_bytes(data[pos + 1: pos + _HEADER], "little")
    end = pos + _HEADER + length
    salvage = channels is not None
    if opcode == Opcode.CHUNK:
        records, after, note = _chunk_at(data, pos, length, channels or set(), salvage)
        return opcode, records, after, note
    if opcode not in _OPCODES:
        if salvage:  # a chunk whose opcode alone is damaged still frames and checks
            try:
                records, after, note = _chunk_at(data, pos, length, set(), False)
            except _Damage:
                pass
            else:
                return Opcode.CHUNK, records, after, "its record type byte is damaged"
        raise _Damage(f"unknown record type 0x{opcode:02x}")
    if end > len(data):
        raise _Damage(f"a record of {length} bytes runs past the end of the file")
    stream = ReadDataStream(io.BytesIO(data[pos + _HEADER: end]))
    try:
        if opcode == Opcode.SCHEMA:
            return opcode, [Schema.read(stream)], end, ""
        if opcode == Opcode.CHANNEL:
            return opcode, [Channel.read(stream)], end, ""
        if opcode == Opcode.MESSAGE:
            return opcode, [Message.read(stream, length)], end, ""
    except Exception as err:  # noqa: BLE001 - EOF, UTF-8, struct: the record is damaged
        raise _Damage(first_line(err)) from None
    return opcode, [], end, ""  # indexes, statistics, metadata: rebuilt by the writer


def _next_chunk(data: mmap.mmap | bytes, start: int) -> int | None:
    """Offset of the first chunk at or after ``start`` that reads and checks, else None."""
    pos = data.find(bytes([Opcode.CHUNK]), start)
    while pos != -1:
        try:
            _record_at(data, pos)  # strict: only a chunk that checks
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
            _, found, pos, _ = _record_at(data, pos)
        except _Damage:
            break
        records += found
    return records


def _scan(data: mmap.mmap | bytes) -> _Found:
    found = _Found()
    # The summary repeats every schema and channel: they survive a damaged record that held
    # the only copy in the data section, and its channel ids tell a damaged chunk's walk
    # which messages can be real. The file's own records (read below) take precedence.
    summary = _summary_records(data)
    found.known_channels = {r.id for r in summary if isinstance(r, Channel)}
    pos = len(MCAP_MAGIC)
    while pos < len(data):
        try:
            channels = found.known_channels | set(found.channels)
            opcode, records, after, note = _record_at(data, pos, channels)
        except _Damage as damage:
            resume = _next_chunk(data, pos + 1)
            if resume is None:  # nothing readable after it: cut here, or damage to the end
                found.stopped_at = f"byte {pos}: {damage}"
                break
            found.skipped.append(f"bytes {pos}-{resume}: {damage}")
            pos = resume
            continue
        if note:
            found.skipped.append(f"chunk at byte {pos}: {note}")
        for record in records:
            found.add(record)
        if opcode == Opcode.FOOTER:
            found.footer = True
            break
        pos = after
    else:
        found.stopped_at = "the file ends before its footer (writer stopped?)"
    for record in summary:
        if isinstance(record, Schema) and record.id not in found.schemas:
            found.add(record)
        elif isinstance(record, Channel) and record.id not in found.channels:
            found.add(record)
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
