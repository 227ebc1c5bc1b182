"""The exception types every ClipFix process raises and catches."""

from __future__ import annotations


class ClipFixError(Exception):
    """Base of every error ClipFix raises on purpose."""


class MessageError(ClipFixError, ValueError):
    """A message that does not fit its schema, on the wire or when built.

    Attributes:
        kind: message kind, e.g. "arm_state" ("message" when the payload is not
            even a message envelope).
        field: the offending field, e.g. "q_rad" (or "payload", "v", "kind").
        reason: what is wrong, e.g. "expected shape (7,), got (6,)".
    """

    def __init__(self, kind: str, field: str, reason: str) -> None:
        super().__init__(kind, field, reason)
        self.kind = kind
        self.field = field
        self.reason = reason

    def __str__(self) -> str:
        return f"{self.kind}.{self.field}: {self.reason}"


class ConfigError(ClipFixError, ValueError):
    """A configuration value outside its valid range.

    Attributes:
        name: the parameter, e.g. "window_s".
        value: the rejected value.
        valid: the valid range in words, e.g. "must be > 0".
    """

    def __init__(self, name: str, value: object, valid: str) -> None:
        super().__init__(name, value, valid)
        self.name = name
        self.value = value
        self.valid = valid

    def __str__(self) -> str:
        return f"{self.name}={self.value!r} is invalid: {self.valid}"


class QueryError(ClipFixError, RuntimeError):
    """A queryable answered a query with an error reply instead of a message.

    Attributes:
        key: the key expression that was queried.
        reason: the error text the queryable sent.
    """

    def __init__(self, key: str, reason: str) -> None:
        super().__init__(key, reason)
        self.key = key
        self.reason = reason

    def __str__(self) -> str:
        return f"query {self.key}: {self.reason}"


class RecordError(ClipFixError, ValueError):
    """A recording that cannot be written or read: missing, not a recording, corrupt.

    Attributes:
        path: the file.
        reason: what is wrong, e.g. "record 12 at byte 3456 is corrupt: not msgpack (...)".
    """

    def __init__(self, path: object, reason: str) -> None:
        super().__init__(path, reason)
        self.path = path
        self.reason = reason

    def __str__(self) -> str:
        return f"{self.path}: {self.reason}"
