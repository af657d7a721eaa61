"""The process tests' ROS domain ids stay where Fast DDS can open ports (0..232): above that it
ends the whole test process with exit code 1 and no report (conftest.py)."""

import re
from pathlib import Path

HERE = Path(__file__).parent
OFFSET = re.compile(r"^\w*DOMAIN_OFFSET = (\d+)", re.MULTILINE)
USE = re.compile(r"DOMAIN_OFFSET \+ (\d+)")
# Read from conftest.py's text (importing conftest would make it a package dependency).
_DOMAIN_SPAN = int(re.search(r"^_DOMAIN_SPAN = (\d+)", (HERE / "conftest.py").read_text(),
                             re.MULTILINE).group(1))


def test_session_id_plus_every_offset_is_a_valid_fast_dds_domain():
    largest = {}
    for path in sorted(HERE.glob("test_*.py")):
        text = path.read_text()
        if "DOMAIN_OFFSET) % 230" in text:  # wraps its ids into 1..230 itself
            continue
        for base in OFFSET.findall(text):
            extra = max([0, *map(int, USE.findall(text))])
            largest[path.name] = int(base) + extra
    assert largest["test_curved_road.py"] == 62  # the parse finds the offsets it guards
    worst = max(largest.values())
    assert _DOMAIN_SPAN + worst <= 232, (largest, _DOMAIN_SPAN)
