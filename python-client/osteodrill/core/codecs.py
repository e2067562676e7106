"""Tensors and configurations as the wire carries them: a ``Tensor`` decoded to a numpy array
(:func:`decode`; :class:`_Layout` for a tensor whose dtype and shape the contract fixes), an
array encoded (:func:`encode_f32`), and a model configuration as the TOML document the server
takes (:func:`config_toml`).

Tensors arrive as raw little-endian bytes and are decoded with ``np.frombuffer``; there is
no per-element Python work.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping
from typing import Any

import numpy as np
import tomli_w

from ..v1 import osteodrill_pb2 as pb

_DTYPES: dict[int, np.dtype] = {
    pb.DATA_TYPE_FLOAT32: np.dtype("<f4"),
    pb.DATA_TYPE_FLOAT64: np.dtype("<f8"),
    pb.DATA_TYPE_UINT8: np.dtype("u1"),
    pb.DATA_TYPE_BOOL: np.dtype("?"),
    pb.DATA_TYPE_UINT64: np.dtype("<u8"),
}


def decode(t: pb.Tensor, writable: bool = False) -> np.ndarray:
    """A Tensor as a numpy array of its dtype and shape: a read-only view of the message's
    bytes, or a writable copy."""
    a = np.frombuffer(t.data, dtype=_DTYPES[t.dtype]).reshape(tuple(t.shape))
    return a.copy() if writable else a


_F32 = struct.Struct("<f")


class _Layout:
    """The dtype and shape the wire contract gives one of a step's tensors (``obs``,
    ``reward``, ...): decoding it needs neither read from the message."""

    __slots__ = ("code", "dtype", "shape", "nbytes")

    def __init__(self, code: int, shape: tuple[int, ...]):
        self.code, self.dtype, self.shape = code, _DTYPES[code], shape
        self.nbytes = self.dtype.itemsize * int(np.prod(shape, dtype=np.int64))

    def decode(self, t: pb.Tensor, writable: bool = False) -> np.ndarray:
        """:func:`decode` of ``t``, which has this layout (anything else goes to :func:`decode`)."""
        data = t.data
        if t.dtype != self.code or len(data) != self.nbytes:
            return decode(t, writable)
        # A bytearray copy is a writable buffer: one copy, no read-only array in between.
        return np.frombuffer(bytearray(data) if writable else data, self.dtype).reshape(self.shape)


def encode_f32(a: np.ndarray) -> pb.Tensor:
    a = np.ascontiguousarray(a, dtype="<f4")
    return pb.Tensor(dtype=pb.DATA_TYPE_FLOAT32, shape=list(a.shape), data=a.tobytes())


def config_toml(config: str | Mapping[str, Any] | None) -> str:
    """A model configuration as the TOML document the server takes. ``config`` is a TOML
    string, or a mapping of tables: ``{"bone": {"site": "pedicle"}, "sensors": {...}}``."""
    if config is None:
        return ""
    if isinstance(config, str):
        return config

    def plain(v):
        if isinstance(v, Mapping):
            return {k: plain(x) for k, x in v.items()}
        if isinstance(v, (tuple, list, np.ndarray)):
            return [plain(x) for x in v]
        if isinstance(v, np.generic):
            return v.item()
        return v

    return tomli_w.dumps(plain(dict(config)))
