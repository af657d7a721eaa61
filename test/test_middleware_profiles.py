"""params/cyclonedds.xml, the Cyclone DDS counterpart of params/fastdds_shm.xml: a Cyclone DDS
configuration sized for a full PredictBatch answer, and the stack's processes get it through
CYCLONEDDS_URI on rmw_cyclonedds_cpp (only there, and never over a URI the caller set).

Untested against a running rmw_cyclonedds_cpp (no wheel: docs/integration.md, "Middleware");
this holds what the file says, not how Cyclone DDS performs with it."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from iann_mppi_ros.tools.stack.processes import Stack, fastdds_profile

ROOT = Path(__file__).resolve().parents[1]
CYCLONE = ROOT / "params" / "cyclonedds.xml"
NS = {"c": "https://cdds.io/config"}
ANSWER_BYTES = 1500 * 5 * 8 * 4 * 4  # K x N x H_pred x 4 float32: the 960 KB answer
# Cyclone DDS reads kB and MB as binary units (its config trace: "16MB" is "16 MiB")
UNITS = {"B": 1, "kB": 1024, "KiB": 1024, "MB": 1024**2, "MiB": 1024**2}


def size_bytes(text: str) -> int:
    number, unit = re.fullmatch(r"(\d+)\s*([A-Za-z]+)", text.strip()).groups()
    return int(number) * UNITS[unit]


def test_the_cyclone_profile_is_sized_for_a_full_answer() -> None:
    root = ET.parse(CYCLONE).getroot()
    assert root.tag == "{https://cdds.io/config}CycloneDDS"
    domain = root.find("c:Domain", NS)
    assert domain is not None and domain.get("Id") == "any"
    datagram = size_bytes(domain.find("c:General/c:MaxMessageSize", NS).text)
    assert 14720 < datagram <= 65507  # above the default, within one UDP datagram
    socket = domain.find("c:Internal/c:SocketReceiveBufferSize", NS)
    # asked as max: Cyclone DDS fails to start where the kernel caps below a min
    assert socket.get("min") is None
    assert size_bytes(socket.get("max")) >= 4 * ANSWER_BYTES  # several answers in flight fit
    watermark = size_bytes(domain.find("c:Internal/c:Watermarks/c:WhcHigh", NS).text)
    assert watermark > ANSWER_BYTES
    assert "UNTESTED HERE" in CYCLONE.read_text()


def test_the_stack_sets_the_cyclone_uri_only_on_cyclone(tmp_path, monkeypatch) -> None:
    profile = fastdds_profile()
    assert profile is not None
    stack = Stack(log_dir=tmp_path, domain_id=7, fastdds_profile=profile)
    monkeypatch.delenv("CYCLONEDDS_URI", raising=False)
    monkeypatch.delenv("RMW_IMPLEMENTATION", raising=False)
    assert "CYCLONEDDS_URI" not in stack.env()
    monkeypatch.setenv("RMW_IMPLEMENTATION", "rmw_cyclonedds_cpp")
    env = stack.env()
    assert env["CYCLONEDDS_URI"] == CYCLONE.resolve().as_uri()
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(profile)
    # --no-shm-profile (no Fast DDS profile): the middlewares' defaults, neither file
    assert "CYCLONEDDS_URI" not in Stack(log_dir=tmp_path, domain_id=7).env()
    monkeypatch.setenv("CYCLONEDDS_URI", "file:///etc/my_cyclone.xml")
    assert stack.env()["CYCLONEDDS_URI"] == "file:///etc/my_cyclone.xml"


@pytest.mark.parametrize("name", ["fastdds_shm.xml", "cyclonedds.xml"])
def test_both_profiles_are_installed_with_the_params(name) -> None:
    setup = (ROOT / "setup.py").read_text()
    assert 'glob("params/*.xml")' in setup and (ROOT / "params" / name).is_file()
