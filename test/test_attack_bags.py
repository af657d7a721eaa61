"""Standing attack suite: bad bags and output paths (issue 13, items 2, 3, 15).

A corpus of damaged bags goes through every bag command (info, compare, play, reindex, replan)
in process: each answers with exit 0 (reindex recovering what it can), 1 (damaged input) or 2
(refused), an error is one line on stderr, and nothing raises. Then reindex against a corrupt
chunk, and the output-path policy: no command deletes or overwrites a path it did not create.
The recorder-kill recovery is test_bag_ros.py::test_sigkill_loses_at_most_the_last_second.
"""

from __future__ import annotations

import hashlib
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

pytest.importorskip("rclpy")
msgs = pytest.importorskip("iann_mppi_msgs.msg")

from mcap.reader import make_reader  # noqa: E402
from test_bag_format import CMD_TYPE, OFFER, T0, command, write_command_bag  # noqa: E402

from iann_mppi_ros.bag import BagWriter, open_bag, reindex  # noqa: E402
from iann_mppi_ros.bag.metadata import read_metadata  # noqa: E402
from iann_mppi_ros.core.config import ConfigError  # noqa: E402
from iann_mppi_ros.output_path import OutputPathError  # noqa: E402
from iann_mppi_ros.tools import cli  # noqa: E402

MCAP = "good_0.mcap"


def _good(path: Path) -> Path:
    write_command_bag(path, {s: (0.01 * s, -0.1 * s) for s in range(10)}, with_state=True)
    return path


def _rewrite(path: Path, change: Callable[[bytearray], bytes | bytearray]) -> None:
    path.write_bytes(bytes(change(bytearray(path.read_bytes()))))


def _flip(data: bytearray) -> bytearray:
    data[600] ^= 0x40  # inside the first chunk: its CRC no longer matches
    return data


def _bad_bags(root: Path) -> dict[str, Path]:
    """name -> path; every one is damaged in another way (the bag folder is named 'good')."""
    corpus = {}
    for name, damage in {
        "truncated": lambda d: _rewrite(d / MCAP, lambda b: b[:-300]),
        "flipped_byte": lambda d: _rewrite(d / MCAP, _flip),
        "empty_mcap": lambda d: (d / MCAP).write_bytes(b""),
        "bad_magic": lambda d: _rewrite(d / MCAP, lambda b: b"NOTMCAP!" + b[8:]),
        "killed_no_metadata": lambda d: (_rewrite(d / MCAP, lambda b: b[:-300]),
                                         (d / "metadata.yaml").unlink()),
        "garbage_metadata": lambda d: (d / "metadata.yaml").write_text(": [ not yaml"),
        "metadata_names_missing_file": lambda d: (d / MCAP).rename(d / "moved.bin"),
        "two_mcaps_no_metadata": lambda d: (shutil.copy(d / MCAP, d / "b.mcap"),
                                            (d / "metadata.yaml").unlink()),
        "empty_folder": lambda d: [p.unlink() for p in list(d.iterdir())],
    }.items():
        folder = root / name / "good"
        _good(folder)
        damage(folder)
        corpus[name] = folder
    (root / "not_a_bag.txt").write_text("hello")
    corpus["plain_text_file"] = root / "not_a_bag.txt"
    corpus["missing"] = root / "missing"
    return corpus


COMMANDS: dict[str, Callable[[Path, Path, Path], list[str]]] = {
    "info": lambda bag, good, out: ["bag", "info", str(bag)],
    "compare": lambda bag, good, out: ["bag", "compare", str(bag), str(good)],
    "play": lambda bag, good, out: ["bag", "play", str(bag), "--rate", "100",
                                    "--wait-for-subscribers", "0"],
    "reindex": lambda bag, good, out: ["bag", "reindex", str(bag)],
    "replan": lambda bag, good, out: ["bag", "replan", str(bag), "-o", str(out)],
}


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_bag_command_survives_the_bad_bag_corpus(name, tmp_path, capsys,
                                                       ros_domain) -> None:
    good = _good(tmp_path / "reference" / "good")
    corpus = _bad_bags(tmp_path / "corpus")
    outcomes = {}
    for case, bag in corpus.items():
        code = cli.main(COMMANDS[name](bag, good, tmp_path / "out" / case))
        out, err = capsys.readouterr()
        outcomes[case] = code
        assert code in (0, 1, 2), (case, code)
        assert "Traceback" not in err + out, case
        if code != 0:
            assert len(err.strip().splitlines()) == 1, (case, err)  # one line, on stderr
            assert "error" in err and out == "", (case, out)
    if name == "reindex":  # what can be recovered is, and then reads as a bag
        recovered = {case for case, code in outcomes.items() if code == 0}
        assert recovered == {"truncated", "flipped_byte", "killed_no_metadata",
                             "garbage_metadata"}
        for case in recovered:
            assert open_bag(corpus[case]).info.topics, case
        # The corpus bags hold one chunk. Its flipped byte is in a schema record, which the
        # summary repeats: nothing is lost (it cost the whole chunk before), nor by the cut.
        assert open_bag(corpus["flipped_byte"]).info.message_count == 21
        assert open_bag(corpus["truncated"]).info.message_count == 21
    else:  # info reads only the summary, which a flipped byte in a chunk leaves intact
        succeeded = {case for case, code in outcomes.items() if code == 0}
        assert succeeded == ({"flipped_byte"} if name == "info" else set()), outcomes
    assert not (tmp_path / "out").exists()  # no replan output for a bag it cannot read


def test_reindex_keeps_every_message_outside_the_damaged_records(tmp_path) -> None:
    path = tmp_path / "bag"
    with BagWriter(path, chunk_size=2048) as writer:
        writer.add_topic("/control_command", CMD_TYPE, [OFFER])
        for i in range(300):
            writer.write("/control_command", command(i, 0.0, 0.0), T0 + i)
    mcap = path / "bag_0.mcap"
    with mcap.open("rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes,
                        key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 6
    original = mcap.read_bytes()
    bad = chunks[len(chunks) // 2]
    flipped = bad.chunk_start_offset + 300  # inside one message record of that chunk
    _rewrite(mcap, lambda b: b[:flipped] + bytes([b[flipped] ^ 1]) + b[flipped + 1:])
    damaged = mcap.read_bytes()
    (lost,) = [i for i, (a, b) in enumerate(_message_spans(original)) if a <= flipped < b]

    result = reindex(path)  # it used to drop the whole chunk (and before that, all after it)
    kept = [m.log_time_ns - T0 for m in open_bag(path).messages()]
    assert kept == [i for i in range(300) if i != lost] and result.message_count == 299
    assert not result.complete and len(result.skipped) == 1 and result.stopped_at == ""
    assert "lost one message record" in result.skipped[0]
    # The old files are kept, byte for byte; a second run never overwrites a backup.
    assert result.backups == [path / "bag_0.mcap.bak", path / "metadata.yaml.bak"]
    assert (path / "bag_0.mcap.bak").read_bytes() == damaged
    again = reindex(path)
    assert again.complete and again.message_count == result.message_count
    assert again.backups[0] == path / "bag_0.mcap.bak1"

    # A damaged chunk length field: framed from the chunk's other length field, nothing lost.
    mcap.write_bytes(original)
    other = chunks[1]
    _rewrite(mcap, lambda b: b[: other.chunk_start_offset + 4] + b"\x7f"
             + b[other.chunk_start_offset + 5:])
    result = reindex(path, keep_backup=False)
    assert [m.log_time_ns - T0 for m in open_bag(path).messages()] == list(range(300))
    assert len(result.skipped) == 1 and "length field is damaged" in result.skipped[0]
    assert result.backups == []


SAMPLE = Path(__file__).resolve().parents[1] / "bags" / "sample_merge"


def _message_spans(mcap: bytes) -> list[tuple[int, int]]:
    """File offsets ``[start, end)`` of every message record in the chunks, in file order,
    read here on its own (chunk fields, then the records by their opcodes and lengths)."""
    spans, pos = [], len(b"\x89MCAP0\r\n")
    while pos < len(mcap) and mcap[pos] != 0x02:  # up to the footer
        length = int.from_bytes(mcap[pos + 1: pos + 9], "little")
        if mcap[pos] == 0x06:  # chunk: 3 x u64, u32 CRC, compression string, u64 length
            name = int.from_bytes(mcap[pos + 37: pos + 41], "little")
            inner, end = pos + 49 + name, pos + 9 + length
            while inner < end:
                size = 9 + int.from_bytes(mcap[inner + 1: inner + 9], "little")
                if mcap[inner] == 0x05:
                    spans.append((inner, inner + size))
                inner += size
        pos += 9 + length
    return spans


def _flip_positions(mcap: bytes) -> list[int]:
    """The sample bag's big chunk's middle, its header fields and one message record's opcode
    and length bytes, a schema, a message index, a summary channel, and seeded others."""
    import random

    with SAMPLE.joinpath(next(p.name for p in SAMPLE.glob("*.mcap"))).open("rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    big = max(chunks, key=lambda c: c.chunk_length)
    at = big.chunk_start_offset
    spans = _message_spans(mcap)
    record = next(a for a, _ in spans if a > at + big.chunk_length // 3)
    positions = [len(mcap) // 2, at + big.chunk_length // 2,
                 at, at + 1, at + 9 + 24, at + 9 + 32,  # opcode, length, CRC, records length
                 record, record + 1, record + 8,  # a message's opcode, length low / high byte
                 200,  # a schema record in the first chunk
                 at + big.chunk_length + 10,  # a message index after the big chunk
                 len(mcap) - 8000]  # a channel in the summary
    rng = random.Random(26)
    return positions + [rng.randrange(8, len(mcap) - 8) for _ in range(4)]


def test_reindex_loses_only_the_records_holding_a_flipped_byte(tmp_path) -> None:
    """One flipped byte anywhere in the sample bag (uncompressed chunks, the big one 376 KB)
    loses at most the message whose record holds it, and every message kept is the original's
    byte for byte. Flipping the middle byte used to lose its whole chunk (426 of 622 kept)."""
    (name,) = [p.name for p in SAMPLE.glob("*.mcap")]
    mcap = (SAMPLE / name).read_bytes()
    originals = sorted((m.topic, m.log_time_ns, m.publish_time_ns, m.data)
                       for m in open_bag(SAMPLE).messages())
    assert len(originals) == 622
    spans = _message_spans(mcap)
    assert len(spans) == 622
    with (SAMPLE / name).open("rb") as f:
        summary = make_reader(f).get_summary()
    topics = {c.id: c.topic for c in summary.channels.values()}

    def message_at(start: int, end: int) -> tuple:
        record = mcap[start:end]
        return (topics[int.from_bytes(record[9:11], "little")],
                int.from_bytes(record[15:23], "little"),
                int.from_bytes(record[23:31], "little"), record[31:])

    for position in _flip_positions(mcap):
        folder = tmp_path / f"flip{position}"
        shutil.copytree(SAMPLE, folder)
        damaged = bytearray(mcap)
        damaged[position] ^= 0x5A
        (folder / name).write_bytes(bytes(damaged))
        result = reindex(folder, keep_backup=False)
        expected = list(originals)
        for start, end in spans:
            if start <= position < end:
                expected.remove(message_at(start, end))
        kept = sorted((m.topic, m.log_time_ns, m.publish_time_ns, m.data)
                      for m in open_bag(folder).messages())
        assert result.message_count == len(kept), position
        assert kept == expected, (position, len(kept), len(expected), result.skipped)


def test_reindex_walks_a_chunk_with_several_damaged_bytes(tmp_path) -> None:
    """40 bytes zeroed over a message record's header: the CRC cannot locate that, so the
    chunk's records are walked; the damaged one and its neighbour (whose next header no longer
    reads) are lost, every other message is kept, and the result says it is unverified."""
    (name,) = [p.name for p in SAMPLE.glob("*.mcap")]
    mcap = (SAMPLE / name).read_bytes()
    spans = _message_spans(mcap)
    index = len(spans) // 2
    start = spans[index][0]
    damaged = mcap[:start - 4] + bytes(40) + mcap[start + 36:]
    folder = tmp_path / "bag"
    shutil.copytree(SAMPLE, folder)
    (folder / name).write_bytes(damaged)
    result = reindex(folder, keep_backup=False)
    originals = {m.log_time_ns: m.data for m in open_bag(SAMPLE).messages()}
    kept = {m.log_time_ns: m.data for m in open_bag(folder).messages()}
    lost = {int.from_bytes(mcap[a + 15: a + 23], "little") for a, _ in spans[index - 1: index + 1]}
    assert kept == {t: d for t, d in originals.items() if t not in lost}
    assert result.message_count == 620
    assert len(result.skipped) == 1 and "unverified" in result.skipped[0]


def _digest(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.iterdir()}


def test_replan_never_writes_over_its_input_or_foreign_files(tmp_path, capsys) -> None:
    bag = _good(tmp_path / "bag")
    before = _digest(bag)
    # Item 2: -o set to the input replaced its messages; -o inside it is as bad.
    for output in (bag, bag / "inner", tmp_path):
        for force in ([], ["--force"]):
            code = cli.main(["bag", "replan", str(bag), "-o", str(output), *force])
            _, err = capsys.readouterr()
            assert code == 2 and "input" in err and len(err.strip().splitlines()) == 1
    # A folder of unrelated files: refused, and with --force still refused (not a bag).
    foreign = tmp_path / "notes"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    for force, reason in (([], "already exists"), (["--force"], "holds 'notes.txt'")):
        code = cli.main(["bag", "replan", str(bag), "-o", str(foreign), *force])
        _, err = capsys.readouterr()
        assert code == 2 and reason in err, err
    assert (foreign / "notes.txt").read_text() == "keep me"
    assert _digest(bag) == before
    assert not (tmp_path / "notes_logs").exists() and not (tmp_path / "bag_logs").exists()


def test_bag_writer_force_replaces_only_a_bag(tmp_path) -> None:
    old = _good(tmp_path / "old")
    with pytest.raises(OutputPathError, match="already exists; pass --force"):
        BagWriter(old)
    BagWriter(old, overwrite=True).close()  # a bag: replaced
    assert read_metadata(old).message_count == 0
    foreign = tmp_path / "mixed"
    _good(foreign)
    (foreign / "README").write_text("mine")
    with pytest.raises(OutputPathError, match="holds 'README'"):
        BagWriter(foreign, overwrite=True)
    assert (foreign / "README").read_text() == "mine" and (foreign / "metadata.yaml").exists()


def test_recorder_refuses_an_existing_output_naming_the_key(tmp_path, ros_context) -> None:
    from iann_mppi_ros.bag.config import RecorderConfig
    from iann_mppi_ros.nodes.bag_recorder import BagRecorder

    existing = _good(tmp_path / "existing")
    with pytest.raises(ConfigError) as err:
        BagRecorder(RecorderConfig(output=str(existing)), context=ros_context)
    assert err.value.key == "output" and "--force" in str(err.value)


def test_bench_refuses_an_existing_json_before_measuring(tmp_path, capsys) -> None:
    results = tmp_path / "bench.json"
    results.write_text("{}")
    code = cli.main(["bench", "--json", str(results), "--predictors", "cv", "--no-peer"])
    _, err = capsys.readouterr()
    assert code == 2 and "already exists; pass --force" in err
    assert results.read_text() == "{}"
