"""The context-manager protocol over ``close()``, for every ClipFix object that holds a resource."""

from __future__ import annotations

from types import TracebackType
from typing import Self


class Closable:
    """``with obj:`` closes ``obj`` at the block's end, whatever ends it; subclasses define ``close``."""

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
