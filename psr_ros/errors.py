"""Errors that the `psr` tool maps to exit codes: bad input is 2, a failed analysis is 1."""

from __future__ import annotations


class PsrError(Exception):
    """Base of psr_ros errors whose message is written for the user."""

    exit_code = 1


class InputError(PsrError, ValueError):
    """A file, argument or request the user supplied is unusable; the message says the fix."""

    exit_code = 2


class AnalysisError(PsrError, RuntimeError):
    """Valid input, but the analysis could not reach a result (the message says why)."""

    exit_code = 1
