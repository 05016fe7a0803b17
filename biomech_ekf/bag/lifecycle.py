"""The life cycle the bag reader and the bag writers share.

``with`` opens; a clean exit closes; an exception aborts (a writer leaves no usable bag behind,
a reader just closes).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from types import TracebackType
from typing import TypeVar

_Lifecycle = TypeVar("_Lifecycle", bound="BagLifecycle")


class BagLifecycle(ABC):
    """open on entering a ``with`` block, :meth:`close` on a clean exit, :meth:`abort` on an exception."""

    @abstractmethod
    def open(self: _Lifecycle) -> _Lifecycle:
        """Open (idempotent)."""

    @abstractmethod
    def close(self) -> None:
        """Finish and release (idempotent)."""

    def abort(self) -> None:
        """Stop after an exception; a reader has nothing to undo and just closes."""
        self.close()

    def __enter__(self: _Lifecycle) -> _Lifecycle:
        return self.open()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
