"""Where the components run. The driver loop in ``runner.py`` is written once against this.

``LocalBackend`` calls methods directly and returns already-resolved futures, so the local
debug mode is the same loop in one process, with no Ray import, under pdb. ``RayBackend``
(``rvop_dist/ray_backend.py``) runs each component as a Ray actor.
"""

from __future__ import annotations

from typing import Any, Protocol, Sequence


class Handle(Protocol):
    def call(self, method: str, *args: Any, num_returns: int = 1, **kwargs: Any) -> Any: ...


class Backend(Protocol):
    name: str

    def spawn(self, cls: type, *args: Any, role: str, index: int = 0, **kwargs: Any) -> Handle: ...
    def wait(self, futures: Sequence[Any], *, num_returns: int = 1, timeout: float | None = None) -> tuple[list, list]: ...
    def get(self, future: Any) -> Any: ...
    def put(self, value: Any) -> Any: ...
    def shutdown(self) -> None: ...


class LocalFuture:
    """A finished call: holds its value."""

    __slots__ = ("value",)

    def __init__(self, value: Any) -> None:
        self.value = value


class LocalHandle:
    def __init__(self, obj: Any) -> None:
        self.obj = obj

    def call(self, method: str, *args: Any, num_returns: int = 1, **kwargs: Any) -> Any:
        args = tuple(_resolve(a) for a in args)
        kwargs = {k: _resolve(v) for k, v in kwargs.items()}
        value = getattr(self.obj, method)(*args, **kwargs)
        if num_returns == 1:
            return LocalFuture(value)
        return tuple(LocalFuture(v) for v in value)


def _resolve(value: Any) -> Any:
    return value.value if isinstance(value, LocalFuture) else value


class LocalBackend:
    name = "local"

    def spawn(self, cls: type, *args: Any, role: str, index: int = 0, **kwargs: Any) -> LocalHandle:
        return LocalHandle(cls(*args, **kwargs))

    def wait(self, futures: Sequence[Any], *, num_returns: int = 1, timeout: float | None = None) -> tuple[list, list]:
        return list(futures), []

    def get(self, future: Any) -> Any:
        return _resolve(future)

    def put(self, value: Any) -> LocalFuture:
        return LocalFuture(value)

    def shutdown(self) -> None:
        pass
