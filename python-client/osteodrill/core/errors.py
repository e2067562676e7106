"""Typed exceptions for the statuses the osteodrill server returns."""

from __future__ import annotations

import grpc


class OsteodrillError(Exception):
    """Base class: a call to the osteodrill server failed. ``code`` is the gRPC status."""

    def __init__(self, message: str, code: grpc.StatusCode | None = None):
        super().__init__(message)
        self.message = message
        self.code = code


class InvalidArgumentError(OsteodrillError, ValueError):
    """A request field (``field``) was wrong: action shape or dtype, NaN, a config key..."""

    def __init__(self, message: str, code: grpc.StatusCode | None = None):
        super().__init__(message, code)
        # The server's messages start with the field: "actions: shape must be [4, 2], ..."
        self.field = message.split(":", 1)[0].strip() if ":" in message else None


class SessionNotFoundError(OsteodrillError, LookupError):
    """The session is closed, was reaped after its lease, or never existed."""


class ResourceExhaustedError(OsteodrillError):
    """A server limit (sessions, environments, message size) would be exceeded."""


class FailedPreconditionError(OsteodrillError):
    """The request is well formed but the session cannot serve it now (step before reset...)."""


class SessionClosedError(FailedPreconditionError):
    """The session (or the env holding it) was closed by this client: make a new one."""


class UnauthenticatedError(OsteodrillError, PermissionError):
    """The server wants a bearer token this client did not give or that it does not know
    (``token=``, or ``OSTEODRILL_TOKEN``)."""


class VersionMismatchError(FailedPreconditionError):
    """Client and server speak different protocol or task versions; the message says which."""


class ServerNotFoundError(OsteodrillError, FileNotFoundError):
    """No ``osteodrill-server`` binary was found to start; the message says where to get one."""


class ServerUnavailableError(OsteodrillError, ConnectionError):
    """The server cannot be reached, died, or did not answer within the deadline."""


def from_rpc_error(err: grpc.RpcError, server_log: str | None = None) -> OsteodrillError:
    """Maps a gRPC error to the matching exception, keeping the server's message."""
    code = err.code() if hasattr(err, "code") else None
    message = err.details() if hasattr(err, "details") else str(err)
    return _typed(code, message or str(code), server_log)


def from_code(code: int, message: str) -> OsteodrillError:
    """The exception of a status given by its numeric gRPC code (the shared-memory plane's)."""
    known = next((c for c in grpc.StatusCode if c.value[0] == code), None)
    return _typed(known, message or str(known or code))


def _typed(code: grpc.StatusCode | None, message: str, server_log: str | None = None) -> OsteodrillError:
    if code == grpc.StatusCode.INVALID_ARGUMENT:
        return InvalidArgumentError(message, code)
    if code == grpc.StatusCode.NOT_FOUND:
        return SessionNotFoundError(message, code)
    if code == grpc.StatusCode.UNAUTHENTICATED:
        return UnauthenticatedError(message, code)
    if code in (grpc.StatusCode.RESOURCE_EXHAUSTED, grpc.StatusCode.OUT_OF_RANGE):
        return ResourceExhaustedError(message, code)
    if code == grpc.StatusCode.FAILED_PRECONDITION:
        if "protocol" in message and "upgrade" in message:
            return VersionMismatchError(message, code)
        return FailedPreconditionError(message, code)
    if code in (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.DEADLINE_EXCEEDED, grpc.StatusCode.CANCELLED):
        if server_log:
            message = f"{message}\n--- server stderr (last lines) ---\n{server_log}"
        return ServerUnavailableError(message, code)
    return OsteodrillError(message, code)
