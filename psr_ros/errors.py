"""Errors that the `psr` tool maps to exit codes (bad input 2, failed analysis 1); its warnings."""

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


class PsrWarning(UserWarning):
    """Input accepted with a default the user should know of; the message says how to state it.

    The `psr` tool prints each distinct one once per run on stderr.
    """
