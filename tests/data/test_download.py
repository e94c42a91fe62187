"""The PCPNet download against a small archive served on 127.0.0.1, and the offline error."""

import functools
import http.server
import socket
import threading
import zipfile

import numpy as np
import pytest

from adafit.data.download import download_pcpnet, main
from adafit.data.io import read_xyz


@pytest.fixture
def server(tmp_path):
    site = tmp_path / "site"
    site.mkdir()
    with zipfile.ZipFile(site / "pclouds.zip", "w") as zf:
        zf.writestr("pclouds/tiny100k.xyz", "0 0 0\n1 0 0\n0 1 0\n")
        zf.writestr("pclouds/tiny100k.pidx", "0\n2\n")
        zf.writestr("pclouds/testset_all.txt", "tiny100k\n")
    (site / "notzip.zip").write_text("hello")
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(site))
    handler.log_message = lambda *a: None
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    t = threading.Thread(target=httpd.serve_forever, daemon=True)
    t.start()
    yield f"http://127.0.0.1:{httpd.server_address[1]}"
    httpd.shutdown()


def test_download_extracts_archive(server, tmp_path):
    dest = tmp_path / "data" / "pcpnet"
    seen = []
    files = download_pcpnet(dest, url=f"{server}/pclouds.zip", progress=lambda d, t: seen.append((d, t)))
    assert sorted(f.name for f in files) == ["testset_all.txt", "tiny100k.pidx", "tiny100k.xyz"]
    np.testing.assert_array_equal(read_xyz(dest / "tiny100k.xyz")[1], [1, 0, 0])
    assert seen and seen[-1][0] == seen[-1][1]
    assert sorted(p.name for p in dest.iterdir()) == ["testset_all.txt", "tiny100k.pidx", "tiny100k.xyz"]


def test_download_errors(server, tmp_path):
    dest = tmp_path / "dest"
    with pytest.raises(ValueError, match="HTTP 404"):
        download_pcpnet(dest, url=f"{server}/missing.zip")
    with pytest.raises(ValueError, match="not return a zip"):
        download_pcpnet(dest, url=f"{server}/notzip.zip")
    assert list(dest.iterdir()) == []  # nothing half-written


def test_offline_is_one_clear_line(tmp_path, capsys):
    # a port on loopback where nothing listens
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    rc = main(["--dest", str(tmp_path), "--url", f"http://127.0.0.1:{port}/pclouds.zip", "--timeout", "2"])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert err.startswith("error: PCPNet download: could not reach") and "offline" in err
    assert len(err.splitlines()) == 1
