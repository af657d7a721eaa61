"""``iann-mppi data fetch`` without the network: a synthetic sdist served by a fake index. The
archive is fetched as a file (nothing of it runs), checked against its pinned sha256, each
extracted file against its own pin; the cache is checked the same way, and a symlinked cache
is refused."""

from __future__ import annotations

import hashlib
import io
import json
import tarfile
from pathlib import Path

import pytest

from iann_mppi_ros.tools import cli
from iann_mppi_ros.tools.data import cli as data_cli

INDEX = "https://index.invalid/simple/"
ARCHIVE_URL = "https://files.invalid/packages/ab/" + data_cli.ARCHIVE_FILE
FILES = {"USA_US101-1_1_T-1.xml": b"<commonRoad>one</commonRoad>",
         "USA_Peach-3_1_T-1.xml": b"<commonRoad>two</commonRoad>"}


def sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def make_archive(files: dict[str, bytes], marker: Path) -> bytes:
    """An sdist whose setup.py would leave ``marker`` if anything ran it."""
    members = {f"pkg/scenarios/{name}": data for name, data in files.items()}
    members["pkg/scenarios/runtime/USA_US101-1_1_T-1.xml"] = b"a repeat"
    members["pkg/scenarios/DEU_LocationALower-11_10_T-1.xml"] = b"highD"
    members["pkg/setup.py"] = f"open({str(marker)!r}, 'w').write('ran')\n".encode()
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w:gz") as tar:
        for name, data in members.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    return buffer.getvalue()


class FakeIndex:
    """Serves the project page (PEP 691 JSON) and the archive; records what was asked."""

    def __init__(self, archive: bytes, listed_sha: str | None = None) -> None:
        self.archive = archive
        self.listed_sha = listed_sha or sha(archive)
        self.requests: list[str] = []

    def __call__(self, url: str, limit: int) -> bytes:
        self.requests.append(url)
        if url == INDEX + "commonroad-reach/":
            return json.dumps({"meta": {"api-version": "1.1"}, "name": "commonroad-reach",
                               "files": [{"filename": "other.whl", "url": "x", "hashes": {}},
                                         {"filename": data_cli.ARCHIVE_FILE, "url": ARCHIVE_URL,
                                          "hashes": {"sha256": self.listed_sha}}]}).encode()
        if url == ARCHIVE_URL:
            return self.archive
        raise AssertionError(f"unexpected request {url}")


@pytest.fixture
def index(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> FakeIndex:
    archive = make_archive(FILES, tmp_path / "setup_py_ran")
    monkeypatch.setattr(data_cli, "ARCHIVE_SHA256", sha(archive))
    monkeypatch.setattr(data_cli, "NGSIM_FILES", {n: sha(d) for n, d in FILES.items()})
    monkeypatch.setattr(data_cli, "pip_index_url", lambda: INDEX)
    fake = FakeIndex(archive)
    monkeypatch.setattr(data_cli, "http_get", fake)

    def no_subprocess(*args, **kwargs):
        raise AssertionError(f"fetch ran a process: {args}")
    monkeypatch.setattr(data_cli.subprocess, "run", no_subprocess)
    return fake


def test_fetch_downloads_the_sdist_file_without_running_it(tmp_path: Path,
                                                            index: FakeIndex) -> None:
    folder = data_cli.fetch(tmp_path / "cache")
    assert sorted(p.name for p in folder.iterdir()) == sorted(FILES)
    assert all((folder / n).read_bytes() == d for n, d in FILES.items())
    assert index.requests == [INDEX + "commonroad-reach/", ARCHIVE_URL]
    assert not (tmp_path / "setup_py_ran").exists()
    # A second fetch uses the verified cache and downloads nothing.
    assert data_cli.fetch(tmp_path / "cache") == folder
    assert len(index.requests) == 2


def test_fetch_refuses_an_archive_with_the_wrong_hash(tmp_path: Path, index: FakeIndex,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    index.archive = b"not the archive"
    index.listed_sha = sha(index.archive)  # the index agrees with what it serves
    with pytest.raises(data_cli.FetchError, match="sha256 .* expected "
                                                  + data_cli.ARCHIVE_SHA256[:12]):
        data_cli.fetch(tmp_path / "cache")
    assert not data_cli.scenarios_dir(tmp_path / "cache").exists()
    # An index that lists another hash is refused before the archive is downloaded at all.
    index.requests.clear()
    index.listed_sha = "0" * 64
    with pytest.raises(data_cli.FetchError, match="the index lists .* with sha256 0000"):
        data_cli.fetch(tmp_path / "cache")
    assert index.requests == [INDEX + "commonroad-reach/"]


def test_fetch_refuses_an_archive_member_that_does_not_match_its_pin(
        tmp_path: Path, index: FakeIndex, monkeypatch: pytest.MonkeyPatch) -> None:
    pins = dict(data_cli.NGSIM_FILES, **{"USA_Peach-3_1_T-1.xml": "1" * 64})
    monkeypatch.setattr(data_cli, "NGSIM_FILES", pins)
    with pytest.raises(data_cli.FetchError, match="USA_Peach-3_1_T-1.xml has sha256 .* not the "
                                                  "pinned one"):
        data_cli.fetch(tmp_path / "cache")
    assert not (data_cli.scenarios_dir(tmp_path / "cache") / "USA_Peach-3_1_T-1.xml").exists()


def test_cached_files_are_checked_against_their_pins(
        tmp_path: Path, index: FakeIndex, capsys: pytest.CaptureFixture[str]) -> None:
    cache = tmp_path / "cache"
    folder = data_cli.fetch(cache)
    edited = folder / "USA_US101-1_1_T-1.xml"
    edited.write_bytes(b"<commonRoad>edited</commonRoad>")
    assert cli.main(["data", "fetch", "--cache", str(cache)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert f"cache file '{edited}' has sha256" in err and "edited or damaged" in err
    edited.write_bytes(FILES[edited.name])
    foreign = folder / "USA_Foreign-1_1_T-1.xml"
    foreign.write_bytes(b"<commonRoad/>")
    assert cli.main(["data", "fetch", "--cache", str(cache)]) == 1
    assert f"cache file '{foreign}' is not one of the pinned" in capsys.readouterr().err
    foreign.unlink()
    # A missing file is fetched again.
    edited.unlink()
    assert cli.main(["data", "fetch", "--cache", str(cache)]) == 0
    assert edited.read_bytes() == FILES[edited.name] and len(index.requests) == 4


def test_benchmark_on_the_default_cache_checks_it(
        tmp_path: Path, index: FakeIndex, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    out = tmp_path / "bench"
    assert cli.main(["data", "benchmark", "--out", str(out)]) == 1
    assert "not in the cache" in capsys.readouterr().err
    folder = data_cli.fetch()
    (folder / "USA_US101-1_1_T-1.xml").write_bytes(b"<commonRoad>edited</commonRoad>")
    for command in ("benchmark", "replay"):
        assert cli.main(["data", command, "--out", str(out)]) == 1
        assert "edited or damaged" in capsys.readouterr().err
    assert not out.exists()


def test_symlinked_cache_is_refused(tmp_path: Path, index: FakeIndex,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    link = tmp_path / "cache"
    link.symlink_to(elsewhere)
    assert cli.main(["data", "fetch", "--cache", str(link)]) == 2
    assert f"cache folder '{link}' is a symbolic link" in capsys.readouterr().err
    assert not any(elsewhere.iterdir()) and index.requests == []
    # A link further down (the version folder) is refused the same way.
    real = tmp_path / "real"
    real.mkdir()
    (real / f"commonroad-reach-{data_cli.ARCHIVE_VERSION}").symlink_to(elsewhere)
    with pytest.raises(data_cli.FetchError, match="is a symbolic link") as err:
        data_cli.fetch(real)
    assert err.value.code == 2 and not any(elsewhere.iterdir())


def test_archive_url_from_a_simple_html_page() -> None:
    page = (f'<a href="../../packages/ab/{data_cli.ARCHIVE_FILE}#sha256={"a" * 64}">x</a>'
            '<a href="../../packages/cd/commonroad_reach-2025.2.1-py3-none-any.whl">y</a>')
    url, digest = data_cli.archive_url("https://mirror.invalid/simple", page.encode())
    assert url == f"https://mirror.invalid/packages/ab/{data_cli.ARCHIVE_FILE}"
    assert digest == "a" * 64
    with pytest.raises(data_cli.FetchError, match="does not list"):
        data_cli.archive_url(INDEX, b"<html></html>")


def test_pip_index_url_follows_pip_configuration(monkeypatch: pytest.MonkeyPatch) -> None:
    class Listing:
        stdout = ("global.find-links='/opt/wheels'\n"
                  "global.index-url='https://mirror.invalid/simple'\n")
    monkeypatch.delenv("PIP_INDEX_URL", raising=False)
    monkeypatch.setattr(data_cli.subprocess, "run", lambda *a, **k: Listing())
    assert data_cli.pip_index_url() == "https://mirror.invalid/simple"
    Listing.stdout = ""
    assert data_cli.pip_index_url() == data_cli.DEFAULT_INDEX
    monkeypatch.setenv("PIP_INDEX_URL", "https://env.invalid/simple")
    assert data_cli.pip_index_url() == "https://env.invalid/simple"


def test_download_failures_are_fetch_errors(monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(data_cli.FetchError, match="cannot download foo://x"):
        data_cli.http_get("foo://x", 10)
    monkeypatch.setenv("PIP_CERT", "/nonexistent/bundle.pem")
    with pytest.raises(data_cli.FetchError, match="cannot download https://x.invalid/"):
        data_cli.http_get("https://x.invalid/", 10)
