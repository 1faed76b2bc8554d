"""Tests for uwdepth.download: verified, resumable downloads and defensive archive extraction.

HTTP behaviour is exercised against a throwaway server on 127.0.0.1 whose
handler can honour or ignore Range requests and cut a response short.
"""

from __future__ import annotations

import email.message
import hashlib
import io
import re
import socket
import tarfile
import threading
import time
import zipfile
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest

import uwdepth.data.download as download_module
from uwdepth.checksum import sha256_of
from uwdepth.data.download import download, fetch_archive, safe_extract
from uwdepth.errors import UwdepthError

PAYLOAD = bytes(range(256)) * 40  # 10 KiB, every byte value, so misplaced offsets show up
PAYLOAD_SHA256 = hashlib.sha256(PAYLOAD).hexdigest()
WRONG_SHA256 = "0" * 64


# --------------------------------------------------------------------------- local HTTP server


class _DataHandler(BaseHTTPRequestHandler):
    """Serves ``server.files``; Range support and truncation are switched on the server object."""

    def do_GET(self) -> None:  # noqa: N802 - name fixed by BaseHTTPRequestHandler
        server = self.server
        range_header = self.headers.get("Range")
        server.range_headers.append(range_header)
        body = server.files.get(self.path.split("?", 1)[0])
        if body is None:
            self.send_error(404)
            return
        start = 0
        if server.honour_range and range_header:
            start = int(re.fullmatch(r"bytes=(\d+)-", range_header).group(1))
            if start >= len(body):
                self.send_response(416)
                self.send_header("Content-Range", f"bytes */{len(body)}")
                self.send_header("Content-Length", "0")
                self.end_headers()
                return
            self.send_response(206)
            self.send_header("Content-Range", f"bytes {start}-{len(body) - 1}/{len(body)}")
        else:
            self.send_response(200)
        remainder = body[start:]
        self.send_header("Content-Length", str(len(remainder)))
        self.end_headers()
        # Announcing the full length but sending half imitates a dropped connection.
        sent = remainder[: len(remainder) // 2] if server.truncate else remainder
        step = 1 << 16 if server.slow else max(1, len(sent))
        for at in range(0, len(sent), step):
            self.wfile.write(sent[at:at + step])
            if server.slow:
                self.wfile.flush()
                time.sleep(0.02)
        server.bytes_sent += len(sent)

    def log_message(self, format, *args) -> None:  # noqa: A002 - signature fixed by the base class
        """Keep test output quiet."""


@pytest.fixture
def server(monkeypatch):
    """A bounded HTTP server on 127.0.0.1, shut down after the test."""
    for variable in ("http_proxy", "https_proxy", "all_proxy", "HTTP_PROXY", "HTTPS_PROXY", "ALL_PROXY"):
        monkeypatch.delenv(variable, raising=False)  # a proxy must not intercept loopback requests
    httpd = ThreadingHTTPServer(("127.0.0.1", 0), _DataHandler)
    httpd.files = {}
    httpd.honour_range = True
    httpd.truncate = False
    httpd.slow = False  # 64 KiB every 20 ms, so that a download can be killed half-way
    httpd.range_headers = []
    httpd.bytes_sent = 0
    httpd.url = lambda path: f"http://127.0.0.1:{httpd.server_address[1]}{path}"
    thread = threading.Thread(target=httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    thread.start()
    try:
        yield httpd
    finally:
        httpd.shutdown()
        httpd.server_close()
        thread.join(timeout=5)


# --------------------------------------------------------------------------- downloads


def test_sha256_of_matches_hashlib(tmp_path):
    path = tmp_path / "blob"
    path.write_bytes(PAYLOAD)
    assert sha256_of(path, chunk=1000) == PAYLOAD_SHA256


def test_download_verifies_checksum_and_renames(server, tmp_path):
    server.files["/data.bin"] = PAYLOAD
    dest = tmp_path / "cache" / "data.bin"
    result = download(server.url("/data.bin"), dest, PAYLOAD_SHA256.upper(), progress=False, timeout=5)
    assert result == dest
    assert dest.read_bytes() == PAYLOAD
    assert not (tmp_path / "cache" / "data.bin.part").exists()


def test_checksum_mismatch_leaves_no_final_file_and_removes_part(server, tmp_path):
    server.files["/data.bin"] = PAYLOAD
    dest = tmp_path / "data.bin"
    url = server.url("/data.bin")
    with pytest.raises(UwdepthError) as caught:
        download(url, dest, WRONG_SHA256, progress=False, timeout=5)
    message = str(caught.value)
    assert message == f"{url}: checksum mismatch (expected {WRONG_SHA256}, got {PAYLOAD_SHA256})"
    assert not dest.exists()
    assert not (tmp_path / "data.bin.part").exists()


def test_resume_appends_after_partial_part(server, tmp_path):
    server.files["/data.bin"] = PAYLOAD
    dest = tmp_path / "data.bin"
    (tmp_path / "data.bin.part").write_bytes(PAYLOAD[:3000])
    download(server.url("/data.bin"), dest, PAYLOAD_SHA256, progress=False, timeout=5)
    assert dest.read_bytes() == PAYLOAD
    assert server.range_headers == ["bytes=3000-"]
    assert server.bytes_sent == len(PAYLOAD) - 3000


def test_restart_from_zero_when_server_ignores_range(server, tmp_path):
    server.files["/data.bin"] = PAYLOAD
    server.honour_range = False
    dest = tmp_path / "data.bin"
    # A prefix that does not match the data: appending after it would fail the checksum.
    (tmp_path / "data.bin.part").write_bytes(b"\xff" * 3000)
    download(server.url("/data.bin"), dest, PAYLOAD_SHA256, progress=False, timeout=5)
    assert dest.read_bytes() == PAYLOAD
    assert server.range_headers == ["bytes=3000-"]
    assert server.bytes_sent == len(PAYLOAD)


def test_overlong_part_is_discarded_after_416(server, tmp_path):
    server.files["/data.bin"] = PAYLOAD
    dest = tmp_path / "data.bin"
    (tmp_path / "data.bin.part").write_bytes(PAYLOAD + b"extra")
    download(server.url("/data.bin"), dest, PAYLOAD_SHA256, progress=False, timeout=5)
    assert dest.read_bytes() == PAYLOAD
    assert server.range_headers == [f"bytes={len(PAYLOAD) + 5}-", None]


def test_dropped_connection_keeps_part_and_next_run_resumes(server, tmp_path):
    server.files["/data.bin"] = PAYLOAD
    server.truncate = True
    dest = tmp_path / "data.bin"
    part = tmp_path / "data.bin.part"
    url = server.url("/data.bin")
    with pytest.raises(UwdepthError, match=re.escape(f"{url}: connection closed after {len(PAYLOAD) // 2} of")):
        download(url, dest, PAYLOAD_SHA256, progress=False, timeout=5)
    assert not dest.exists()
    assert part.read_bytes() == PAYLOAD[: len(PAYLOAD) // 2]

    server.truncate = False
    download(url, dest, PAYLOAD_SHA256, progress=False, timeout=5)
    assert dest.read_bytes() == PAYLOAD
    assert server.range_headers[-1] == f"bytes={len(PAYLOAD) // 2}-"


def test_existing_verified_file_is_not_downloaded_again(server, tmp_path):
    server.files["/data.bin"] = PAYLOAD
    dest = tmp_path / "data.bin"
    dest.write_bytes(PAYLOAD)
    download(server.url("/data.bin"), dest, PAYLOAD_SHA256, progress=False, timeout=5)
    assert server.range_headers == []


def test_existing_file_with_wrong_content_is_replaced(server, tmp_path):
    server.files["/data.bin"] = PAYLOAD
    dest = tmp_path / "data.bin"
    dest.write_bytes(b"stale")
    download(server.url("/data.bin"), dest, PAYLOAD_SHA256, progress=False, timeout=5)
    assert dest.read_bytes() == PAYLOAD
    assert server.range_headers == [None]


def test_http_error_is_reported_with_url_and_status(server, tmp_path):
    url = server.url("/missing.bin")
    with pytest.raises(UwdepthError, match=re.escape(f"{url}: download failed (HTTP 404")):
        download(url, tmp_path / "missing.bin", None, progress=False, timeout=5)
    assert not (tmp_path / "missing.bin").exists()


def test_network_error_names_url_and_keeps_part(tmp_path):
    with socket.socket() as probe:  # grab a free port, then close it so nothing listens there
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    url = f"http://127.0.0.1:{port}/data.bin"
    part = tmp_path / "data.bin.part"
    part.write_bytes(b"partial")
    with pytest.raises(UwdepthError, match=re.escape(f"{url}: download failed (")):
        download(url, tmp_path / "data.bin", None, progress=False, timeout=5)
    assert part.read_bytes() == b"partial"
    assert not (tmp_path / "data.bin").exists()


class _ScriptedResponse(io.BytesIO):
    """A stand-in response whose body is longer than the length it announces."""

    status = 200

    def __init__(self, body: bytes, announced: int) -> None:
        super().__init__(body)
        self.headers = email.message.Message()
        self.headers["Content-Length"] = str(announced)


def test_body_longer_than_content_length_is_refused(monkeypatch, tmp_path):
    monkeypatch.setattr(download_module, "_open", lambda url, timeout, headers: _ScriptedResponse(b"x" * 500, 100))
    url = "http://example.invalid/data.bin"
    with pytest.raises(UwdepthError, match=re.escape(f"{url}: server sent more than the 100 bytes")):
        download(url, tmp_path / "data.bin", None, progress=False)
    assert not (tmp_path / "data.bin").exists()
    assert not (tmp_path / "data.bin.part").exists()


def test_file_url(tmp_path):
    source = tmp_path / "source.bin"
    source.write_bytes(PAYLOAD)
    dest = tmp_path / "out" / "copy.bin"
    download(source.as_uri(), dest, PAYLOAD_SHA256, progress=False)
    assert dest.read_bytes() == PAYLOAD


@pytest.mark.parametrize("url", ["ftp://example.org/data.tar", "data.tar", "javascript:alert(1)"])
def test_unsupported_scheme_is_refused(url, tmp_path):
    with pytest.raises(UwdepthError, match=re.escape(f"{url}: unsupported URL scheme")):
        download(url, tmp_path / "data.tar", None, progress=False)
    assert list(tmp_path.iterdir()) == []


def test_malformed_checksum_is_refused_before_downloading(tmp_path):
    source = tmp_path / "source.bin"
    source.write_bytes(PAYLOAD)
    with pytest.raises(UwdepthError, match="sha256 must be 64 hexadecimal characters"):
        download(source.as_uri(), tmp_path / "copy.bin", "abc123", progress=False)
    assert not (tmp_path / "copy.bin").exists()


# --------------------------------------------------------------------------- archive builders


def _tar_file(bundle: tarfile.TarFile, name: str, data: bytes) -> None:
    info = tarfile.TarInfo(name)
    info.size = len(data)
    bundle.addfile(info, io.BytesIO(data))


def _tar_link(bundle: tarfile.TarFile, name: str, linkname: str, kind: bytes = tarfile.SYMTYPE) -> None:
    info = tarfile.TarInfo(name)
    info.type = kind
    info.linkname = linkname
    bundle.addfile(info)


def _make_tar(path: Path, build, mode: str = "w") -> Path:
    with tarfile.open(path, mode) as bundle:
        build(bundle)
    return path


def _make_zip(path: Path, entries: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as bundle:
        for name, data in entries.items():
            bundle.writestr(zipfile.ZipInfo(name), data, compress_type=zipfile.ZIP_DEFLATED)
    return path


def _leftovers(directory: Path) -> list[str]:
    """Scratch directories that extraction should have cleaned up."""
    return sorted(p.name for p in directory.iterdir() if p.name.startswith((".tmp-", ".old-")))


def _refusal(archive: Path, target: Path, **kwargs) -> str:
    with pytest.raises(UwdepthError) as caught:
        safe_extract(archive, target, **kwargs)
    assert not target.exists(), "a refused archive must not produce a target"
    assert _leftovers(target.parent) == []
    return str(caught.value)


# --------------------------------------------------------------------------- unsafe archives


def test_tar_with_absolute_path_is_refused(tmp_path):
    archive = _make_tar(tmp_path / "abs.tar", lambda b: _tar_file(b, "/etc/evil.txt", b"x"))
    message = _refusal(archive, tmp_path / "out")
    assert message == f"{archive}: refusing member '/etc/evil.txt': path is absolute"


def test_tar_with_parent_escape_is_refused(tmp_path):
    def build(bundle):
        _tar_file(bundle, "fine/../ok.txt", b"inside")  # '..' that stays inside is allowed
        _tar_file(bundle, "sub/../../evil.txt", b"outside")

    archive = _make_tar(tmp_path / "dotdot.tar", build)
    message = _refusal(archive, tmp_path / "out")
    assert message.startswith(f"{archive}: refusing member 'sub/../../evil.txt'")
    assert "resolves outside the target directory" in message
    assert not (tmp_path / "evil.txt").exists()


def test_tar_with_escaping_symlink_is_refused(tmp_path):
    archive = _make_tar(tmp_path / "symlink.tar", lambda b: _tar_link(b, "data/escape", "../../outside"))
    message = _refusal(archive, tmp_path / "out")
    assert message.startswith(f"{archive}: refusing member 'data/escape'")
    assert "link target '../../outside' resolves outside" in message


def test_tar_with_absolute_symlink_is_refused(tmp_path):
    archive = _make_tar(tmp_path / "abslink.tar", lambda b: _tar_link(b, "passwd", "/etc/passwd"))
    message = _refusal(archive, tmp_path / "out")
    assert message == f"{archive}: refusing member 'passwd': link target '/etc/passwd' is absolute"


def test_tar_path_through_symlink_is_refused(tmp_path):
    # 'here/..' looks like '.' on paper, but on disk it is the parent of the target.
    def build(bundle):
        _tar_link(bundle, "here", ".")
        _tar_link(bundle, "up", "here/..")

    archive = _make_tar(tmp_path / "chain.tar", build)
    message = _refusal(archive, tmp_path / "out")
    assert message.startswith(f"{archive}: refusing member 'up'")
    assert "passes through the symbolic link 'here'" in message


def test_tar_file_written_through_symlink_is_refused(tmp_path):
    def build(bundle):
        _tar_file(bundle, "dir/inner.txt", b"x")
        _tar_link(bundle, "alias", "dir")
        _tar_file(bundle, "ALIAS/second.txt", b"y")  # case differs: still the link on case-insensitive disks

    archive = _make_tar(tmp_path / "through.tar", build)
    message = _refusal(archive, tmp_path / "out")
    assert message.startswith(f"{archive}: refusing member 'ALIAS/second.txt'")


def test_tar_with_escaping_hardlink_is_refused(tmp_path):
    archive = _make_tar(tmp_path / "hard.tar", lambda b: _tar_link(b, "grab", "../secret.txt", tarfile.LNKTYPE))
    message = _refusal(archive, tmp_path / "out")
    assert message.startswith(f"{archive}: refusing member 'grab'")
    assert "link target '../secret.txt' resolves outside" in message


def test_tar_hardlink_to_unknown_member_is_refused(tmp_path):
    archive = _make_tar(tmp_path / "hard2.tar", lambda b: _tar_link(b, "grab", "not-there.txt", tarfile.LNKTYPE))
    message = _refusal(archive, tmp_path / "out")
    assert message == (
        f"{archive}: refusing member 'grab': hard link to 'not-there.txt', which is not an earlier regular file"
    )


@pytest.mark.parametrize(
    ("kind", "reason"),
    [(tarfile.FIFOTYPE, "is a FIFO"), (tarfile.CHRTYPE, "is a device file"), (tarfile.BLKTYPE, "is a device file")],
)
def test_tar_special_files_are_refused(tmp_path, kind, reason):
    def build(bundle):
        info = tarfile.TarInfo("dev/thing")
        info.type = kind
        bundle.addfile(info)

    archive = _make_tar(tmp_path / "special.tar", build)
    assert _refusal(archive, tmp_path / "out") == f"{archive}: refusing member 'dev/thing': {reason}"


def test_tar_over_size_budget_is_refused(tmp_path):
    def build(bundle):
        _tar_file(bundle, "a.bin", b"a" * 600)
        _tar_file(bundle, "b.bin", b"b" * 600)

    archive = _make_tar(tmp_path / "big.tar.gz", build, "w:gz")
    message = _refusal(archive, tmp_path / "out", max_total_bytes=1000)
    assert message == f"{archive}: refusing member 'b.bin': declared sizes reach 1200 bytes, over the limit of 1000"


def test_zip_with_parent_escape_is_refused(tmp_path):
    archive = _make_zip(tmp_path / "dotdot.zip", {"ok.txt": b"fine", "../evil.txt": b"outside"})
    message = _refusal(archive, tmp_path / "out")
    assert message == f"{archive}: refusing member '../evil.txt': path resolves outside the target directory"
    assert not (tmp_path / "evil.txt").exists()


def test_zip_with_absolute_path_is_refused(tmp_path):
    archive = _make_zip(tmp_path / "abs.zip", {"/tmp/evil.txt": b"x"})
    assert _refusal(archive, tmp_path / "out") == f"{archive}: refusing member '/tmp/evil.txt': path is absolute"


def test_zip_bomb_over_size_budget_is_refused(tmp_path):
    # 2 MiB of zeros deflates to a few KiB: small on disk, large once expanded.
    archive = _make_zip(tmp_path / "bomb.zip", {"readme.txt": b"hi", "zeros.bin": bytes(2 << 20)})
    assert archive.stat().st_size < 20_000
    message = _refusal(archive, tmp_path / "out", max_total_bytes=1 << 20)
    assert message == (
        f"{archive}: refusing member 'zeros.bin': declared sizes reach {(2 << 20) + 2} bytes, "
        f"over the limit of {1 << 20}"
    )


def test_copy_stops_when_entry_outgrows_declared_size(tmp_path):
    sink = io.BytesIO()
    archive = tmp_path / "liar.zip"
    with pytest.raises(UwdepthError) as caught:
        download_module._copy_limited(io.BytesIO(b"z" * 5000), sink, 1000, archive=archive, member="big.bin")
    assert str(caught.value) == f"{archive}: refusing member 'big.bin': it expands beyond its declared 1000 bytes"
    assert len(sink.getvalue()) <= 1000


def test_zip_symlink_entry_is_refused(tmp_path):
    archive = tmp_path / "link.zip"
    with zipfile.ZipFile(archive, "w") as bundle:
        info = zipfile.ZipInfo("link")
        info.create_system = 3
        info.external_attr = (0o120777 << 16)
        bundle.writestr(info, "../../etc/passwd")
    message = _refusal(archive, tmp_path / "out")
    assert message.startswith(f"{archive}: refusing member 'link': is a symbolic link")


@pytest.mark.parametrize("name", ["garbage.tar.gz", "garbage.zip", "garbage.tar"])
def test_garbage_is_not_a_readable_archive(tmp_path, name):
    archive = tmp_path / name
    archive.write_bytes(b"this is not an archive at all\n" * 50)
    assert _refusal(archive, tmp_path / "out").startswith(f"{archive}: not a readable archive (")


def test_truncated_tar_gz_is_not_a_readable_archive(tmp_path):
    good = _make_tar(tmp_path / "good.tar.gz", lambda b: _tar_file(b, "noise.bin", PAYLOAD * 4), "w:gz")
    archive = tmp_path / "cut.tar.gz"
    archive.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    assert _refusal(archive, tmp_path / "out").startswith(f"{archive}: not a readable archive (")


def test_truncated_zip_is_not_a_readable_archive(tmp_path):
    good = _make_zip(tmp_path / "good.zip", {"noise.bin": PAYLOAD * 4})
    archive = tmp_path / "cut.zip"
    archive.write_bytes(good.read_bytes()[:-30])
    assert _refusal(archive, tmp_path / "out").startswith(f"{archive}: not a readable archive (")


def test_missing_archive_is_reported(tmp_path):
    archive = tmp_path / "nope.tar"
    assert _refusal(archive, tmp_path / "out") == f"{archive}: archive not found"


# --------------------------------------------------------------------------- good archives


def test_good_tar_gz_extracts(tmp_path):
    def build(bundle):
        _tar_file(bundle, "./images/a.png", b"image-a")
        _tar_file(bundle, "images/nested/b.png", b"image-b")
        _tar_link(bundle, "latest", "images/a.png")
        _tar_link(bundle, "copy.png", "images/a.png", tarfile.LNKTYPE)

    archive = _make_tar(tmp_path / "good.tar.gz", build, "w:gz")
    target = tmp_path / "out"
    assert safe_extract(archive, target) == target
    assert (target / "images" / "a.png").read_bytes() == b"image-a"
    assert (target / "images" / "nested" / "b.png").read_bytes() == b"image-b"
    assert (target / "latest").is_symlink()
    assert (target / "latest").read_bytes() == b"image-a"
    assert (target / "copy.png").read_bytes() == b"image-a"
    assert _leftovers(tmp_path) == []


def test_parent_steps_that_stay_inside_are_extracted_normalised(tmp_path):
    def build(bundle):
        _tar_file(bundle, "fresh/../ok.txt", b"tar")

    tar_archive = _make_tar(tmp_path / "inside.tar", build)
    safe_extract(tar_archive, tmp_path / "from-tar")
    assert sorted(p.name for p in (tmp_path / "from-tar").iterdir()) == ["ok.txt"]
    assert (tmp_path / "from-tar" / "ok.txt").read_bytes() == b"tar"

    zip_archive = _make_zip(tmp_path / "inside.zip", {"fresh/../ok.txt": b"zip"})
    safe_extract(zip_archive, tmp_path / "from-zip")
    assert sorted(p.name for p in (tmp_path / "from-zip").iterdir()) == ["ok.txt"]
    assert (tmp_path / "from-zip" / "ok.txt").read_bytes() == b"zip"


def test_good_tar_xz_extracts(tmp_path):
    archive = _make_tar(tmp_path / "good.tar.xz", lambda b: _tar_file(b, "depth/0001.tif", b"depth"), "w:xz")
    safe_extract(archive, tmp_path / "out")
    assert (tmp_path / "out" / "depth" / "0001.tif").read_bytes() == b"depth"


def test_tar_without_extraction_filters_still_vetted_and_sanitised(monkeypatch, tmp_path):
    # Pretend to be a Python whose tarfile predates filter="data".
    monkeypatch.delattr(tarfile, "data_filter", raising=False)

    def build(bundle):
        info = tarfile.TarInfo("tool.sh")
        info.size = 2
        info.mode = 0o4777
        bundle.addfile(info, io.BytesIO(b"#!"))

    good = _make_tar(tmp_path / "modes.tar", build)
    safe_extract(good, tmp_path / "out")
    assert (tmp_path / "out" / "tool.sh").stat().st_mode & 0o7777 == 0o755

    bad = _make_tar(tmp_path / "bad.tar", lambda b: _tar_link(b, "escape", "../../x"))
    assert "link target '../../x' resolves outside" in _refusal(bad, tmp_path / "out2")


def test_good_zip_extracts(tmp_path):
    archive = _make_zip(tmp_path / "good.zip", {"imgs/": b"", "imgs/a.png": b"image-a", "imgs/deep/b.png": PAYLOAD})
    target = tmp_path / "out"
    safe_extract(archive, target, max_total_bytes=len(PAYLOAD) + 100)
    assert (target / "imgs" / "a.png").read_bytes() == b"image-a"
    assert (target / "imgs" / "deep" / "b.png").read_bytes() == PAYLOAD
    assert _leftovers(tmp_path) == []


def test_failed_extraction_leaves_existing_target_untouched(tmp_path):
    target = tmp_path / "out"
    target.mkdir()
    (target / "keep.txt").write_text("previous data")
    archive = _make_zip(tmp_path / "bad.zip", {"new.txt": b"new", "../evil.txt": b"x"})
    with pytest.raises(UwdepthError, match=re.escape("'../evil.txt'")):
        safe_extract(archive, target)
    assert sorted(p.name for p in target.iterdir()) == ["keep.txt"]
    assert (target / "keep.txt").read_text() == "previous data"
    assert _leftovers(tmp_path) == []


def test_successful_extraction_replaces_existing_target(tmp_path):
    target = tmp_path / "out"
    target.mkdir()
    (target / "old.txt").write_text("previous data")
    archive = _make_zip(tmp_path / "new.zip", {"new.txt": b"new"})
    safe_extract(archive, target)
    assert sorted(p.name for p in target.iterdir()) == ["new.txt"]
    assert _leftovers(tmp_path) == []


# --------------------------------------------------------------------------- fetch_archive


def test_fetch_archive_requires_checksum_for_remote_urls(tmp_path):
    with pytest.raises(UwdepthError, match=r"^data\.flsea\.sha256 is required with data\.flsea\.url$"):
        fetch_archive("https://example.org/flsea.tar.gz", None, tmp_path / "cache", tmp_path / "out")
    assert list(tmp_path.iterdir()) == []


def test_fetch_archive_over_http(server, tmp_path):
    archive = _make_zip(tmp_path / "flsea.zip", {"scene/0001.png": b"pixels"})
    server.files["/files/flsea.zip"] = archive.read_bytes()
    digest = sha256_of(archive)
    target = tmp_path / "data" / "flsea"
    result = fetch_archive(server.url("/files/flsea.zip?download=1"), digest, tmp_path / "cache", target)
    assert result == target
    assert (target / "scene" / "0001.png").read_bytes() == b"pixels"
    assert sha256_of(tmp_path / "cache" / "flsea.zip") == digest


def test_fetch_archive_from_file_url_without_checksum(tmp_path):
    archive = _make_tar(tmp_path / "local.tar.gz", lambda b: _tar_file(b, "a.txt", b"local"), "w:gz")
    target = tmp_path / "out"
    fetch_archive(archive.as_uri(), None, tmp_path / "cache", target)
    assert (target / "a.txt").read_bytes() == b"local"
    assert (tmp_path / "cache" / "local.tar.gz").is_file()


def test_fetch_archive_refuses_cache_name_equal_to_target(tmp_path):
    source = tmp_path / "flsea"
    source.write_bytes(b"whatever")
    with pytest.raises(UwdepthError, match="would collide with the extraction target"):
        fetch_archive(source.as_uri(), None, tmp_path / "downloads", tmp_path / "downloads" / "flsea")
    assert not (tmp_path / "downloads").exists()


def test_fetch_archive_refuses_a_decompression_bomb(tmp_path):
    archive = tmp_path / "bomb.tar.gz"
    payload = b"\0" * (4 << 20)  # 4 MiB of zeros compresses to a few KiB
    with tarfile.open(archive, "w:gz") as tar:
        info = tarfile.TarInfo("canyons/zeros.bin")
        info.size = len(payload)
        tar.addfile(info, io.BytesIO(payload))
    assert archive.stat().st_size * download_module.EXPANSION_LIMIT < len(payload)
    with pytest.raises(UwdepthError, match="declared sizes reach"):
        fetch_archive(archive.as_uri(), None, tmp_path / "cache", tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()


EXTRACT = """
import sys
from pathlib import Path
from uwdepth.data.download import safe_extract
safe_extract(Path(sys.argv[1]), Path(sys.argv[2]))
"""


@pytest.mark.parametrize("exchange, killed_after", [(True, 0), (True, 1), (False, 0), (False, 1), (False, 2)])
def test_an_extraction_killed_at_any_step_leaves_the_old_copy_or_the_new(tmp_path, exchange, killed_after):
    """Killed while extracting (0) or after any rename of its publish (one exchange, or two renames),
    the target holds the old copy or the new one (or, between two renames, neither until the next
    extraction puts the old one back); the next extraction ends with the new one and nothing beside it."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from uwdepth import atomic

    target = tmp_path / "raw"
    target.mkdir()
    (target / "old.txt").write_text("old")
    archive = _make_zip(tmp_path / "new.zip", {f"img{k:03d}.png": PAYLOAD for k in range(400)})
    env = {**os.environ, atomic.FAULT_ENV: str(killed_after), atomic.FAULT_ROOT_ENV: str(tmp_path)}
    env.update({atomic.NO_EXCHANGE_ENV: "1"} if not exchange else {})
    if killed_after == 0:
        proc = subprocess.Popen([sys.executable, "-c", EXTRACT, str(archive), str(target)], env=env)
        while not list(tmp_path.glob(".tmp-raw~*/new/img*")):
            assert proc.poll() is None, "the extraction ended before it could be killed"
            time.sleep(0.001)
        proc.send_signal(signal.SIGKILL)
        assert proc.wait() == -signal.SIGKILL
    else:
        assert subprocess.run([sys.executable, "-c", EXTRACT, str(archive), str(target)], env=env).returncode == 137
    names = sorted(p.name for p in target.iterdir()) if target.exists() else None
    assert names in (["old.txt"], [f"img{k:03d}.png" for k in range(400)], None)
    assert names is not None or (not exchange and killed_after == 1)
    safe_extract(archive, target)
    assert len(list(target.iterdir())) == 400 and _leftovers(tmp_path) == []


DOWNLOAD = """
import sys
from pathlib import Path
from uwdepth.data.download import download
download(sys.argv[1], Path(sys.argv[2]), sys.argv[3], progress=False)
"""


def test_a_download_killed_half_way_resumes_to_the_verified_file(server, tmp_path):
    """SIGKILL while the body streams into .part: no file under the final name; the next run asks
    for the rest (HTTP Range) and renames only the verified whole."""
    import signal
    import subprocess
    import sys

    body = PAYLOAD * 400  # 4 MB: about 1.3 s at the slow rate
    server.files["/big.bin"] = body
    server.slow = True
    dest = tmp_path / "big.bin"
    proc = subprocess.Popen([sys.executable, "-c", DOWNLOAD, server.url("/big.bin"), str(dest),
                             hashlib.sha256(body).hexdigest()])
    part = tmp_path / "big.bin.part"
    while not (part.exists() and part.stat().st_size > 0):
        assert proc.poll() is None, "the download ended before it could be killed"
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    assert proc.wait() == -signal.SIGKILL
    assert not dest.exists() and 0 < part.stat().st_size < len(body)
    server.slow = False
    assert download(server.url("/big.bin"), dest, hashlib.sha256(body).hexdigest(), progress=False) == dest
    assert dest.read_bytes() == body and not part.exists()
    assert server.range_headers[-1] is not None and server.range_headers[-1] != "bytes=0-"
