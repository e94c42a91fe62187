"""Download of the official PCPNet archive into ``<data root>/pcpnet``.

``python -m adafit.data.download [--dest DIR] [--url URL]``. The archive is streamed to a
temporary file, checked to be a zip, and extracted; nothing is left half-written.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import urllib.error
import urllib.request
import zipfile
from collections.abc import Callable
from pathlib import Path

from adafit.cli import cli_main

PCPNET_URL = "http://geometry.cs.ucl.ac.uk/projects/2018/pcpnet/pclouds.zip"


def download_pcpnet(
    dest: str | os.PathLike,
    *,
    url: str = PCPNET_URL,
    timeout: float = 30.0,
    progress: Callable[[int, int | None], None] | None = None,
) -> list[Path]:
    """Fetch the PCPNet zip from ``url`` and extract its files into ``dest``.

    ``progress(bytes_done, bytes_total_or_None)`` is called while downloading. Returns the
    extracted files. Raises ``ValueError`` with one clear line when the server cannot be reached
    or the download is not a valid archive.
    """
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".pclouds-", suffix=".zip", dir=dest)
    os.close(fd)
    try:
        try:
            with urllib.request.urlopen(url, timeout=timeout) as resp, open(tmp, "wb") as fh:
                total = resp.headers.get("Content-Length")
                total = int(total) if total and total.isdigit() else None
                done = 0
                while chunk := resp.read(1 << 20):
                    fh.write(chunk)
                    done += len(chunk)
                    if progress is not None:
                        progress(done, total)
        except urllib.error.HTTPError as exc:
            raise ValueError(f"PCPNet download: {url} answered HTTP {exc.code} ({exc.reason})") from None
        except (urllib.error.URLError, TimeoutError, ConnectionError, OSError) as exc:
            reason = getattr(exc, "reason", exc)
            raise ValueError(
                f"PCPNet download: could not reach {url} ({reason}); are you offline? "
                f"Download the archive elsewhere and unzip it into {dest}"
            ) from None
        if not zipfile.is_zipfile(tmp):
            raise ValueError(f"PCPNet download: {url} did not return a zip archive")
        out = []
        staging = Path(tempfile.mkdtemp(prefix=".pclouds-", dir=dest))
        try:
            with zipfile.ZipFile(tmp) as zf:
                for info in zf.infolist():
                    name = Path(info.filename)
                    if info.is_dir() or name.is_absolute() or ".." in name.parts:
                        continue
                    target = staging / name.name
                    with zf.open(info) as src, open(target, "wb") as dst:
                        shutil.copyfileobj(src, dst)
            for f in sorted(staging.iterdir()):
                final = dest / f.name
                os.replace(f, final)
                out.append(final)
        finally:
            shutil.rmtree(staging, ignore_errors=True)
        return out
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


@cli_main
def main(argv: list[str] | None = None) -> int:
    from tqdm import tqdm

    from adafit.data.root import data_root

    ap = argparse.ArgumentParser(prog="python -m adafit.data.download", description="Download the PCPNet archive.")
    ap.add_argument("--dest", type=Path, default=None, help="target directory (default <data root>/pcpnet)")
    ap.add_argument("--url", default=PCPNET_URL)
    ap.add_argument("--timeout", type=float, default=30.0)
    args = ap.parse_args(argv)
    bar = None

    def progress(done, total):
        nonlocal bar
        if bar is None:
            bar = tqdm(total=total, unit="B", unit_scale=True, desc="pclouds.zip")
        bar.update(done - bar.n)

    dest = args.dest or data_root() / "pcpnet"
    try:
        files = download_pcpnet(dest, url=args.url, timeout=args.timeout, progress=progress)
    finally:
        if bar is not None:
            bar.close()
    print(f"extracted {len(files)} files into {dest}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
