"""Progress bars of the long-running `psr` commands and of the offline analyses they call.

Every bar goes through :func:`progress_bar` (tqdm on stderr), so the rule of when one shows is
written once: on by default when stderr is a terminal, off with ``--quiet`` or when stderr is
a pipe or a file (a log must not fill with carriage-return redraws), on with ``--progress``
even then.
"""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING, NoReturn

if TYPE_CHECKING:
    from tqdm import tqdm

__all__ = ['progress_bar', 'progress_wanted']


def progress_wanted(quiet: bool = False, forced: bool = False) -> bool:
    """Whether a command shows progress.

    Args:
        quiet: ``--quiet`` was given.
        forced: ``--progress`` was given (show it even when stderr is not a terminal).

    Returns:
        True to draw progress bars on stderr.
    """
    if quiet:
        return False
    # sys.stderr is looked up now, not at import: tests and callers may have replaced it.
    return forced or bool(getattr(sys.stderr, 'isatty', lambda: False)())


def progress_bar(total: int | None, description: str, unit: str, enabled: bool) -> tqdm[NoReturn]:
    """A tqdm bar on stderr; a disabled one accepts every call and draws nothing.

    Args:
        total: Steps expected (None: unknown).
        description: Label in front of the bar.
        unit: What one step is (``'record'``, ``'fit'``).
        enabled: Draw it (see :func:`progress_wanted`).

    Returns:
        The bar; close it (or use it as a context manager) when done.
    """
    from tqdm import tqdm

    return tqdm(total=total, desc=description, unit=unit, file=sys.stderr,
                disable=not enabled, dynamic_ncols=True, leave=False)
