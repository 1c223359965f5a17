"""Making and copying the estimator's frozen records without re-running ``__init__``.

The records of the per-chunk path (blocks, identifications, filter states, segment and
gyro states, estimates) are frozen dataclasses that keep their fields in the instance
``__dict__`` and have no ``__post_init__``. A frozen dataclass's ``__init__`` sets each
field through ``object.__setattr__`` and ``dataclasses.replace`` goes through it again:
1-3 µs per record, several records per chunk. :func:`make_record` and :func:`evolve`
hand the record its field mapping in one step instead (the values are the caller's own,
of the declared types; nothing is validated, as ``__init__`` would not either).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Generic, TypeVar

__all__ = ["ByIdentity", "evolve", "make_record"]

_T = TypeVar("_T")
_V = TypeVar("_V")

_new = object.__new__
_set = object.__setattr__


def make_record(cls: type[_T], values: dict[str, Any]) -> _T:
    """A ``cls`` whose storage is ``values`` (every field of ``cls``, nothing else)."""
    record = _new(cls)
    _set(record, "__dict__", values)
    return record


def evolve(record: _T, **changes: Any) -> _T:
    """``dataclasses.replace(record, **changes)`` without ``__init__``: a copy of the
    record's field mapping with ``changes``."""
    fields = record.__dataclass_fields__  # type: ignore[attr-defined]
    unknown = changes.keys() - fields.keys()
    if unknown:
        raise TypeError(f"{type(record).__name__} has no field {sorted(unknown)[0]!r}")
    return make_record(type(record), {**record.__dict__, **changes})


class ByIdentity(Generic[_V]):
    """A bounded cache of values computed from frozen objects, keyed by the objects'
    identities and a few scalars: the per-chunk path looks up what a segment's
    configuration and device give (hashing pydantic models cost 2 µs a lookup). Each
    entry holds its objects, so that their ids cannot be reused while it exists; past
    ``size`` entries the cache starts afresh."""

    def __init__(self, size: int = 256) -> None:
        self._size = size
        self._entries: dict[tuple[Any, ...], tuple[tuple[object, ...], _V]] = {}

    def get(self, objs: tuple[object, ...], extra: tuple[Any, ...],
            make: Callable[[], _V]) -> _V:
        """The value for ``objs`` (by identity) and ``extra`` (by value); ``make()`` when
        there is none yet."""
        key = (*map(id, objs), *extra)
        hit = self._entries.get(key)
        if hit is not None and hit[0] == objs:  # the same objects (or, ids reused, equal)
            return hit[1]
        value = make()
        if len(self._entries) >= self._size:
            self._entries.clear()
        self._entries[key] = (objs, value)
        return value
