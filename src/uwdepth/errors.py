"""Errors the user can act on, and the one place that turns them into an exit code.

Every reader, validator and stage raises :class:`UwdepthError` (or a subclass) for
problems with the user's input or environment. Entry points wrap their ``main`` in
:func:`run_cli`, which prints the message as a single line and exits non-zero
without a traceback; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import sys
from typing import Callable, Sequence


class UwdepthError(Exception):
    """A problem with the user's input or environment, reported as one line without traceback."""

    exit_code = 1


class ConfigError(UwdepthError):
    """An invalid parameter: unknown key, wrong type or out-of-range value."""

    exit_code = 2


def run_cli(main: Callable[[Sequence[str] | None], int | None], argv: Sequence[str] | None = None) -> int:
    """Run ``main(argv)``; report :class:`UwdepthError` as ``error: <message>`` on stderr.

    Returns the process exit code (0, the error's ``exit_code``, or 130 on Ctrl-C).
    """
    try:
        return int(main(argv) or 0)
    except UwdepthError as err:
        message = " ".join(str(err).split())  # one line, whatever the message held
        print(f"error: {message}", file=sys.stderr)
        return err.exit_code
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
