"""What every command-line entry point shares: a parser with ``--version`` and examples, and one
clear line on stderr instead of a traceback.

Exit status: 0 done; 2 a usage error or input the command cannot take (argparse's own errors and
every ``ValueError`` from validation); 1 a failure while running (``RuntimeError``, ``OSError``:
a solver that failed, a disk that is full, a file that cannot be written); 130 interrupted (SIGINT,
Ctrl-C) and 143 terminated (SIGTERM), each with the one line ``interrupted``.
"""

from __future__ import annotations

import argparse
import functools
import os
import signal
import sys
import threading
from collections.abc import Callable

USAGE_ERROR = 2
FAILURE = 1
#: 128 + the signal's number, as a shell reports a command a signal ended.
INTERRUPTED = 128 + signal.SIGINT
TERMINATED = 128 + signal.SIGTERM


class Terminated(BaseException):
    """Raised in the main thread by SIGTERM while a :func:`cli_main` command runs, so that ``finally`` blocks
    and context managers (staging folders, temporary files) clean up as for Ctrl-C."""


def _raise_terminated(signum, frame):
    raise Terminated(signum)


def _interrupted() -> None:
    """Close the progress bars the interrupt left open (so the message starts its own line), then say so."""
    tqdm_module = sys.modules.get("tqdm")
    for bar in list(getattr(getattr(tqdm_module, "tqdm", None), "_instances", ())):
        try:
            bar.close()
        except (OSError, ValueError, AttributeError):  # a stream already closed: nothing to tidy
            pass
    print("interrupted", file=sys.stderr)


def _interrupt_behind(exc: BaseException) -> int | None:
    """The exit status of a SIGINT or SIGTERM that ``exc`` was raised from or while handling (its ``__cause__`` and
    ``__context__``, as when an interrupt lands in an extension module's import), or None."""
    seen: set[int] = set()
    todo = [exc.__cause__, exc.__context__]
    while todo:
        e = todo.pop()
        if e is None or id(e) in seen:
            continue
        seen.add(id(e))
        if isinstance(e, KeyboardInterrupt):
            return INTERRUPTED
        if isinstance(e, Terminated):
            return TERMINATED
        todo += [e.__cause__, e.__context__]
    return None


def _end_interrupted(status: int, *, as_program: bool) -> int:
    """Say ``interrupted`` and give ``status``. A command run as the program (its caller is ``__main__``: ``python -m
    ...``, a package's ``__main__.py``, a console script) then ends at once: its clean-up has run, and finalising the
    interpreter while native code is still unwinding from the interrupt can crash it."""
    _interrupted()
    if as_program:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    return status


def cli_main(main: Callable[[list[str] | None], int]) -> Callable[[list[str] | None], int]:
    """Decorate a CLI's ``main(argv) -> int``: ``ValueError`` -> ``error: <message>`` and exit 2;
    ``RuntimeError`` / ``OSError`` -> ``failed: <message>`` and exit 1; SIGINT / SIGTERM -> ``interrupted``
    and exit 130 / 143, after the command's own clean-up has run (no traceback)."""

    @functools.wraps(main)
    def wrapper(argv: list[str] | None = None) -> int:
        main_thread = threading.current_thread() is threading.main_thread()
        as_program = sys._getframe(1).f_globals.get("__name__") == "__main__"
        previous = signal.signal(signal.SIGTERM, _raise_terminated) if main_thread else None
        try:
            return main(argv)
        except KeyboardInterrupt:
            return _end_interrupted(INTERRUPTED, as_program=as_program)
        except Terminated:
            return _end_interrupted(TERMINATED, as_program=as_program)
        except Exception as exc:
            status = _interrupt_behind(exc)
            if status is not None:  # an interrupt that native code turned into another error (a module's init)
                return _end_interrupted(status, as_program=as_program)
            if isinstance(exc, ValueError):
                print(f"error: {exc}", file=sys.stderr)
                return USAGE_ERROR
            if isinstance(exc, (RuntimeError, OSError)):
                print(f"failed: {type(exc).__name__}: {exc}", file=sys.stderr)
                return FAILURE
            raise
        finally:
            if main_thread:
                signal.signal(signal.SIGTERM, previous if previous is not None else signal.SIG_DFL)

    return wrapper


def make_parser(prog: str, doc: str | None, *, examples: list[str] = (), script: str | None = None) -> argparse.ArgumentParser:
    """An ``ArgumentParser`` whose description is ``doc``'s first line, whose epilog lists ``examples``
    (and the console script ``script`` that runs the same command), with ``--version``."""
    from adafit import __version__

    lines = []
    if examples:
        lines += ["examples:", *(f"  {e}" for e in examples)]
    if script:
        lines += ["", f"`{script}` is the same command ({prog} ...)."]
    ap = argparse.ArgumentParser(prog=prog, description=doc.strip().splitlines()[0] if doc else None,
                                 epilog="\n".join(lines) or None, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--version", action="version", version=f"%(prog)s (adafit-normals {__version__})")
    return ap


def with_flag(message: str, flag_of: dict[str, str]) -> str:
    """``setting poisson.depth: ...`` -> ``--depth (setting poisson.depth): ...`` when a flag gave that setting."""
    for setting, attr in flag_of.items():
        head = f"setting {setting}:"
        if message.startswith(head):
            return f"--{attr.replace('_', '-')} (setting {setting}):{message[len(head):]}"
    return message


def k_argument(text: str) -> int | str:
    """``--k``'s type: :func:`adafit.normals.parse_k` (an integer >= 3 or ``auto``) as an argparse type."""
    from adafit.normals import parse_k

    try:
        return parse_k(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
