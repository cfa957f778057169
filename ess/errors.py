"""Errors a user can act on; the CLI turns them into one line and an exit code."""

from __future__ import annotations


class UserError(Exception):
    """An error caused by input the user controls (file, option, bus, trace)."""

    exit_code: int = 2


class BusOpenError(UserError):
    """The CAN bus could not be opened with the given interface and channel."""

    exit_code = 3


class TraceError(UserError):
    """A trace file is missing, corrupt or fails a stated tolerance."""

    exit_code = 4
