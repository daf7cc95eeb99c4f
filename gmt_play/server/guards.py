"""Pure-ASGI guards in front of the playground: request body size and the Host header.

Both refuse before the application sees the request: an oversized body is never spooled to disk,
and a page served under a foreign host name (DNS rebinding) never reaches a tokenless API.
"""

from __future__ import annotations

import json
from collections.abc import Iterable

from starlette.exceptions import HTTPException

LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1")


def _header(scope, name: bytes) -> str | None:
    for key, value in scope.get("headers", []):
        if key.lower() == name:
            return value.decode("latin-1")
    return None


async def _send_json(send, status: int, detail: str) -> None:
    body = json.dumps({"detail": detail}).encode()
    # `connection: close`: the unread rest of a refused body is not worth reading to keep the connection.
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
               (b"connection", b"close")]  # fmt: skip
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": body})


class BodyTooLarge(HTTPException):
    """Raised from `receive` once the body passes the limit; FastAPI lets HTTPExceptions through."""

    def __init__(self, detail: str):
        super().__init__(413, detail)


class BodyLimit:
    """Refuse a request body over `limit` bytes with 413: at once when Content-Length says so
    (nothing is read), else (chunked, or a Content-Length that lies) as soon as the bytes that have
    arrived pass the limit, so at most `limit` bytes are ever buffered or spooled."""

    def __init__(self, app, limit: int, detail: str):
        self.app, self.limit, self.detail = app, int(limit), detail

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        declared = _header(scope, b"content-length")
        if declared is not None and declared.strip().isdigit() and int(declared) > self.limit:
            return await _send_json(send, 413, self.detail)
        received = 0
        over = started = False

        async def counting_receive():
            nonlocal received, over
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.limit:
                    over = True
                    raise BodyTooLarge(self.detail)
            return message

        async def guarded_send(message) -> None:
            nonlocal started
            if over and not started:  # whatever the app made of the aborted read, the answer is ours
                return
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, counting_receive, guarded_send)
        except Exception:
            if not over or started:
                raise
        if over and not started:
            await _send_json(send, 413, self.detail)


def host_name(host: str) -> str:
    """The name in a Host header, without the port: 'localhost:8000' -> 'localhost', '[::1]:80' -> '::1'."""
    host = host.strip().lower()
    if host.startswith("["):
        name = host[1 : host.find("]")] if "]" in host else host[1:]
    elif host.count(":") == 1:
        name = host.split(":", 1)[0]
    else:  # a bare name, or a bare IPv6 address
        name = host
    return name.rstrip(".")


class HostCheck:
    """Answer only requests addressed to an allowed host name (any port). On a tokenless loopback
    bind this is what stops DNS rebinding: a foreign page whose name resolves to 127.0.0.1 is the
    same origin as its own name, not as this server, and its requests carry that name."""

    def __init__(self, app, allowed: Iterable[str]):
        self.app = app
        self.allowed = frozenset(host_name(h) for h in allowed if h)

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        host = _header(scope, b"host")
        if host is not None and host_name(host) in self.allowed:
            return await self.app(scope, receive, send)
        if scope["type"] == "websocket":  # a close before accept: the upgrade is refused (HTTP 403)
            await send({"type": "websocket.close", "code": 1008})
            return
        shown = "no Host header" if host is None else f"Host {host[:100]!r}"
        detail = (f"this playground answers to {', '.join(sorted(self.allowed))} only ({shown}); "
                  "serve it under another name with --allowed-host NAME")  # fmt: skip
        await _send_json(send, 421, detail)
