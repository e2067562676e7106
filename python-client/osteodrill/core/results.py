"""What a step gives back: :class:`StepResult` (the batch's arrays) and its infos, a
:class:`LazyInfo` whose values are decoded when first read."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import numpy as np


class _Pending:
    """The value of an info field not decoded yet (never handed out: see :class:`LazyInfo`)."""

    __slots__ = ()

    def __repr__(self) -> str:
        return "<not decoded>"


_PENDING = _Pending()


class LazyInfo(dict):
    """A step's infos: a ``dict`` whose values are decoded when first read.

    Decoding every info field (17 of them, each a numpy view or a Python scalar) costs more
    than the rest of a small step's Python work; most callers read a few fields or none. The
    keys are there from the start, in the spec's order (``in``, ``len``, iteration and
    ``keys()`` decode nothing); a value is decoded by ``fetch(name)`` on its first read
    (``info[name]``, ``get``) and kept. Whatever hands out many values at once (``items()``,
    ``values()``, ``copy()``, ``==``, ``repr``, ``|``, ``dict(info)``, pickling) decodes
    the rest first, so it sees exactly what eager decoding gave. It is a ``dict`` (Gymnasium's
    checker requires one) and can be written to like one (wrappers add ``"episode"``).

    Args:
        names: the keys whose values ``fetch`` gives, in order.
        fetch: decodes the value of one of ``names``.
        eager: further keys with their values, after ``names``.
        fetch_all: decodes every one of ``names`` at once (a mapping from each to its value),
            where that is cheaper than one by one; used when everything is decoded.
    """

    __slots__ = ("_fetch", "_fetch_all")

    def __init__(
        self,
        names: Iterable[str] = (),
        fetch: Callable[[str], Any] | None = None,
        eager: Mapping[str, Any] | None = None,
        fetch_all: Callable[[], Mapping[str, Any]] | None = None,
    ):
        dict.__init__(self, dict.fromkeys(names, _PENDING))
        if eager:
            dict.update(self, eager)
        self._fetch = fetch
        self._fetch_all = fetch_all

    def __getitem__(self, key):
        value = dict.__getitem__(self, key)
        if value is _PENDING:
            value = self._fetch(key)
            dict.__setitem__(self, key, value)
        return value

    def get(self, key, default=None):
        return self[key] if key in self else default

    def pending(self) -> list[str]:
        """The names not decoded yet."""
        return [k for k, v in dict.items(self) if v is _PENDING]

    def _decode_all(self) -> LazyInfo:
        pending = self.pending()
        if pending and self._fetch_all is not None:
            values = self._fetch_all()
            for key in pending:
                dict.__setitem__(self, key, values[key])
        else:
            for key in pending:
                self[key]
        return self

    def as_dict(self) -> dict:
        """A plain ``dict`` of every value (decoded first): what ``dict(info)`` gives, without
        a Python-level call per key."""
        return dict(dict.items(self._decode_all()))

    # A Python-level __iter__ also makes dict(info), {**info} and dict.update(info) go through
    # keys() and __getitem__ (CPython copies a dict subclass's storage directly only when
    # it keeps dict's own iterator), so they never see a pending value.
    def __iter__(self):
        return dict.__iter__(self)

    def items(self):
        return dict.items(self._decode_all())

    def values(self):
        return dict.values(self._decode_all())

    def copy(self) -> dict:
        return self.as_dict()

    def pop(self, key, *default):
        if key in self:
            self[key]
        return dict.pop(self, key, *default)

    def popitem(self):
        return dict.popitem(self._decode_all())

    def setdefault(self, key, default=None):
        return self[key] if key in self else dict.setdefault(self, key, default)

    def __eq__(self, other):
        if isinstance(other, LazyInfo):
            other._decode_all()
        return dict.__eq__(self._decode_all(), other)

    def __ne__(self, other):
        eq = self.__eq__(other)
        return eq if eq is NotImplemented else not eq

    __hash__ = None

    def __or__(self, other):
        return dict.__or__(self._decode_all(), other)

    def __repr__(self) -> str:
        return dict.__repr__(self._decode_all())

    def __reduce__(self):
        # A copy or a pickle is a plain dict of the decoded values (fetch reads a message
        # that does not travel).
        return (dict, (self.copy(),))


@dataclasses.dataclass(frozen=True)
class StepResult:
    """One batched step. Arrays are env-major; ``info`` maps ground-truth names to arrays
    (a :class:`LazyInfo`: each is decoded when first read)."""

    obs: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    info: Mapping[str, np.ndarray]  # a LazyInfo, or a plain dict (pipelined groups merged)
    episode: np.ndarray
    final_obs: np.ndarray | None = None
    final_mask: np.ndarray | None = None
