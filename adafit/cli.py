"""What every command-line entry point shares: a parser with ``--version`` and examples, and one
clear line on stderr instead of a traceback.

Exit status: 0 done; 2 a usage error or input the command cannot take (argparse's own errors and
every ``ValueError`` from validation); 1 a failure while running (``RuntimeError``, ``OSError``:
a solver that failed, a disk that is full, a file that cannot be written).
"""

from __future__ import annotations

import argparse
import functools
import sys
from collections.abc import Callable

USAGE_ERROR = 2
FAILURE = 1


def cli_main(main: Callable[[list[str] | None], int]) -> Callable[[list[str] | None], int]:
    """Decorate a CLI's ``main(argv) -> int``: ``ValueError`` -> ``error: <message>`` and exit 2;
    ``RuntimeError`` / ``OSError`` -> ``failed: <message>`` and exit 1."""

    @functools.wraps(main)
    def wrapper(argv: list[str] | None = None) -> int:
        try:
            return main(argv)
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return USAGE_ERROR
        except (RuntimeError, OSError) as exc:
            print(f"failed: {type(exc).__name__}: {exc}", file=sys.stderr)
            return FAILURE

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


def k_argument(text: str) -> int | str:
    """``--k``'s type: a positive neighbour count or ``auto`` (k from the cloud's estimated noise)."""
    if text == "auto":
        return text
    try:
        k = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer or 'auto', got {text!r}") from None
    if k < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer or 'auto', got {k}")
    return k

