"""SIGINT and SIGTERM end a command with the one line ``interrupted`` and exit status 130 / 143, no
traceback, and the command's staging folders and temporary files cleaned up."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from adafit.cli import INTERRUPTED, TERMINATED, cli_main

ROOT = Path(__file__).resolve().parents[1]
EXPECTED = {signal.SIGINT: 130, signal.SIGTERM: 143}


def _default_sigint():
    """A child started from a background job inherits SIGINT ignored, and Python then keeps it ignored."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start(args: list[str], tmp_path: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "ADAFIT_CACHE": str(tmp_path / "cache"), "OMP_NUM_THREADS": "1"}
    return subprocess.Popen([sys.executable, *args], cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, preexec_fn=_default_sigint)  # noqa: PLW1509 - no thread of ours runs yet


class _Reader(threading.Thread):
    """Collects a stream's text and notes when ``marker`` first appears."""

    def __init__(self, stream, marker: str):
        super().__init__(daemon=True)
        self.stream, self.marker, self.text = stream, marker, ""
        self.seen = threading.Event()

    def run(self):
        for chunk in iter(lambda: self.stream.read(1), ""):
            self.text += chunk
            if self.marker in self.text:
                self.seen.set()


def _last_line(text: str) -> str:
    """The last line as a terminal shows it (a progress bar's ``\\r`` redraws overwritten)."""
    lines = [ln for ln in text.replace("\r\n", "\n").split("\n") if ln.strip()]
    return lines[-1].split("\r")[-1].strip() if lines else ""


def _sphere_xyz(path: Path, n: int = 20_000) -> None:
    i = np.arange(n) + 0.5
    phi, theta = np.arccos(1 - 2 * i / n), np.pi * (1 + 5**0.5) * i
    pts = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], axis=1)
    np.savetxt(path, pts, fmt="%.6f")


def _interrupt(p: subprocess.Popen, err: _Reader, sig: int, *, marker_timeout: float, delay: float) -> tuple[int, str]:
    err.start()
    if err.marker and not err.seen.wait(marker_timeout):
        p.kill()
        pytest.fail(f"the command never printed {err.marker!r}; stderr: {err.text[-2000:]}")
    time.sleep(delay)
    assert p.poll() is None, f"finished before the signal; stderr: {err.text[-2000:]}"
    p.send_signal(sig)
    try:
        rc = p.wait(timeout=120)
    except subprocess.TimeoutExpired:
        p.kill()
        pytest.fail(f"still running 120 s after {signal.Signals(sig).name}")
    err.join(timeout=10)
    return rc, err.text


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_reconstruct_interrupted(tmp_path, sig):
    work = tmp_path / "work"
    work.mkdir()
    shape = work / "sphere.xyz"
    _sphere_xyz(shape)
    quiet = ["--quiet"] if sig == signal.SIGTERM else []  # one run with the stage lines and progress bars, one without
    p = _start(["-m", "pipelines.reconstruct", "--shape", str(shape), "--out", str(work / "r"), "--no-cache", *quiet],
               tmp_path)
    if quiet:  # nothing is printed: wait until the run is well into its stages (imports ~2 s, cleaning, normals)
        err = _Reader(p.stderr, "")
        rc, text = _interrupt(p, err, sig, marker_timeout=0, delay=5.0)
    else:
        err = _Reader(p.stderr, "clean:")  # the cleaning stage is done: normals run now
        rc, text = _interrupt(p, err, sig, marker_timeout=90, delay=1.0)
    assert rc == EXPECTED[sig], text[-2000:]
    assert "Traceback" not in text
    assert _last_line(text) == "interrupted"
    if quiet:
        assert text == "interrupted\n"
    assert sorted(q.name for q in work.iterdir()) == ["sphere.xyz"]  # no output folder, no staging folder


_STAGED = textwrap.dedent("""
    import sys, time
    from adafit.cli import cli_main
    from adafit.data.io import atomic_path, staged_dir

    @cli_main
    def main(argv=None):
        with staged_dir(sys.argv[1]) as tmp:
            (tmp / "report.json").write_text("{}")
            with atomic_path(tmp / "mesh.ply") as part:
                part.write_bytes(b"half a mesh")
                print("staged", flush=True)
                time.sleep(60)
        return 0

    sys.exit(main())
""")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_staging_cleaned_when_interrupted(tmp_path, sig):
    work = tmp_path / "work"
    work.mkdir()
    p = _start(["-c", _STAGED, str(work / "out")], tmp_path)
    assert p.stdout.readline().strip() == "staged"
    assert any(q.name.startswith(".out-staging-") for q in work.iterdir())
    p.send_signal(sig)
    rc = p.wait(timeout=30)
    err = p.stderr.read()
    assert rc == EXPECTED[sig] and err == "interrupted\n"
    assert list(work.iterdir()) == []


def test_a_package_run_as_the_program_ends_at_once(tmp_path):
    """``python -m pkg`` whose ``__main__.py`` calls a ``main`` defined in ``pkg.cli`` (as ``pipelines.reconstruct``):
    after SIGTERM the process ends without finalising the interpreter (no atexit handler runs)."""
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "cli.py").write_text(textwrap.dedent("""
        import atexit, sys, time
        from adafit.cli import cli_main

        atexit.register(lambda: print("finalised", file=sys.stderr, flush=True))

        @cli_main
        def main(argv=None):
            print("running", flush=True)
            time.sleep(60)
            return 0
    """))
    (pkg / "__main__.py").write_text("import sys\nfrom pkg.cli import main\nsys.exit(main())\n")
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{tmp_path}"}
    p = subprocess.Popen([sys.executable, "-m", "pkg"], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "running"
    p.send_signal(signal.SIGTERM)
    assert p.wait(timeout=30) == TERMINATED
    assert p.stderr.read() == "interrupted\n"


def test_exit_statuses_and_handler_restored():
    before = signal.getsignal(signal.SIGTERM)

    @cli_main
    def term(argv=None):
        assert signal.getsignal(signal.SIGTERM) is not before
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)
        return 0

    @cli_main
    def intr(argv=None):
        raise KeyboardInterrupt

    @cli_main
    def bad(argv=None):
        raise ValueError("x.pcd: expected this, got that")

    assert term([]) == TERMINATED == 143
    assert intr([]) == INTERRUPTED == 130
    assert bad([]) == 2
    assert signal.getsignal(signal.SIGTERM) is before


def test_an_interrupt_turned_into_another_error_is_still_an_interrupt():
    """SIGTERM during an extension module's import comes out as ``ImportError: initialization failed`` raised from
    the interrupt (seen with Open3D's): still ``interrupted`` and 143, not a traceback; an error that no interrupt
    caused keeps its own handling."""
    from adafit.cli import Terminated

    @cli_main
    def imported(argv=None):
        try:
            raise Terminated(signal.SIGTERM)
        except Terminated as exc:
            raise ImportError("initialization failed") from exc

    @cli_main
    def while_interrupted(argv=None):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt:
            raise ValueError("x") from None  # the context stays: raised while handling the interrupt

    @cli_main
    def plain(argv=None):
        raise ImportError("no module named nothing")

    assert imported([]) == TERMINATED
    assert while_interrupted([]) == INTERRUPTED
    with pytest.raises(ImportError):
        plain([])
