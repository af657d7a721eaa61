"""docs/reliability.md: every promise names at least one test, and every test it names exists
in the file it names (a renamed or moved test would otherwise leave a promise unheld)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "reliability.md"
# `file.py::test_name` names a file and a test; `::test_name` a test of the last file named,
# which a bare `test_file.py` names too.
REFERENCE = re.compile(r"`((?:test/)?[\w/]+\.py)?(?:::(\w+))?")
PROMISE = re.compile(r"^\s*(\d+)\.\s+\*\*", re.M)


def _tests_in(file: Path) -> set[str]:
    tree = ast.parse(file.read_text(), str(file))
    return {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)}


def named_tests(text: str) -> list[tuple[int, str, str]]:
    """(position, file, test) for every test the text names, in order."""
    out, current = [], None
    for match in REFERENCE.finditer(text):
        file, test = match.groups()
        if file and Path(file).name.startswith("test_"):
            current = file.removeprefix("test/")
        if test:
            assert current, f"`::{test}` names no file before it"
            out.append((match.start(), current, test))
    return out


def test_every_named_test_exists_where_the_page_says() -> None:
    missing = []
    for _, file, test in named_tests(DOC.read_text()):
        path = ROOT / "test" / file
        if not path.is_file():
            missing.append(f"{file}::{test} (no such file)")
        elif test not in _tests_in(path):
            missing.append(f"{file}::{test}")
    assert not missing, f"docs/reliability.md names tests that do not exist: {missing}"


def test_every_promise_names_a_test() -> None:
    text = DOC.read_text()
    starts = [(m.start(), m.group(1)) for m in PROMISE.finditer(text)]
    assert len(starts) >= 10, "the page's numbered promises were not found"
    positions = [position for position, _, _ in named_tests(text)]
    for (start, number), (end, _) in zip(starts, [*starts[1:], (len(text), "")], strict=True):
        assert any(start <= p < end for p in positions), f"promise {number} names no test"


def test_the_checks_can_fail() -> None:
    text = "`test_a.py::t1`, `::t2`, `test_b.py::t3`; `test_c.py` (`::t4`)"
    named = [(file, test) for _, file, test in named_tests(text)]
    assert named == [("test_a.py", "t1"), ("test_a.py", "t2"), ("test_b.py", "t3"),
                     ("test_c.py", "t4")]
    assert "test_every_named_test_exists_where_the_page_says" in _tests_in(Path(__file__))
    assert "no_such_test" not in _tests_in(Path(__file__))
