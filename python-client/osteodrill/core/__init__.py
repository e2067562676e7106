"""The client core: errors (:mod:`.errors`), the server process and channels (:mod:`.server`),
the wire client (:mod:`.client`) and its shared-memory data plane (:mod:`.plane`), progress
lines (:mod:`.progress`), and the one object an env's connection options travel in
(:class:`Connection`, :mod:`.connection`). It imports nothing above it and no optional
dependency (import-linter checks both)."""

from .connection import Connection

__all__ = ["Connection"]
