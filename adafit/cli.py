"""What every command-line entry point shares: bad input ends in one clear line and exit status 2."""

from __future__ import annotations

import functools
import sys
from typing import Callable


def cli_main(main: Callable[[list[str] | None], int]) -> Callable[[list[str] | None], int]:
    """Decorate a CLI's ``main(argv) -> int``: a ``ValueError`` becomes ``error: <message>`` on stderr and exit 2."""

    @functools.wraps(main)
    def wrapper(argv: list[str] | None = None) -> int:
        try:
            return main(argv)
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2

    return wrapper
