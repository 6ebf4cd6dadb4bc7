"""Errors of the log I/O; all are :class:`wvn.errors.InputError`, so callers may catch that."""

from __future__ import annotations

from wvn.errors import InputError

__all__ = [
    "LogError",
    "LogNotFoundError",
    "MessageDecodeError",
    "MissingTopicError",
]


class LogError(InputError):
    """A log cannot be opened, written, or lacks what wvn needs (the message names the path)."""


class LogNotFoundError(LogError, FileNotFoundError):
    """The log path does not exist."""


class MissingTopicError(LogError):
    """A topic wvn needs is absent from the log (the message lists the topics the log has)."""


class MessageDecodeError(LogError):
    """One message cannot be turned into a wvn event: corrupt data or an unsupported encoding.

    Attributes:
        topic: topic of the message.
        t: its time, s (header stamp, or log time when the stamp is zero or unreadable).
    """

    def __init__(self, message: str, topic: str, t: float) -> None:
        super().__init__(message)
        self.topic = topic
        self.t = t
