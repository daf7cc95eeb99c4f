"""Token access for non-loopback binds: one pure-ASGI middleware for HTTP and WebSocket alike.

The token arrives as `?token=`, an `Authorization: Bearer` header or the `gmt_play_token` cookie;
a valid `?token=` sets the cookie, so the page's own requests, its WebSockets and the embedded 3D
view (which cannot carry query strings) authenticate without further effort.
"""

from __future__ import annotations

import hmac
from http.cookies import SimpleCookie
from urllib.parse import parse_qs

COOKIE = "gmt_play_token"


class TokenAuth:
    def __init__(self, app, token: str):
        self.app, self.token = app, token

    def _presented(self, scope) -> tuple[str | None, bool]:
        query = parse_qs(scope.get("query_string", b"").decode())
        if "token" in query:
            return query["token"][0], True
        headers = {k.decode().lower(): v.decode() for k, v in scope.get("headers", [])}
        auth = headers.get("authorization", "")
        if auth.lower().startswith("bearer "):
            return auth[7:].strip(), False
        if "cookie" in headers:
            c = SimpleCookie()
            c.load(headers["cookie"])
            if COOKIE in c:
                return c[COOKIE].value, False
        return None, False

    async def __call__(self, scope, receive, send):
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        token, from_query = self._presented(scope)
        if token is None or not hmac.compare_digest(token, self.token):
            if scope["type"] == "websocket":
                await send({"type": "websocket.close", "code": 1008})
                return
            body = b'{"detail": "a token is required: open the URL that gmt-play serve printed"}'
            await send({"type": "http.response.start", "status": 401,
                        "headers": [(b"content-type", b"application/json")]})  # fmt: skip
            await send({"type": "http.response.body", "body": body})
            return
        if not from_query or scope["type"] != "http":
            return await self.app(scope, receive, send)

        async def send_with_cookie(message):
            if message["type"] == "http.response.start":
                cookie = f"{COOKIE}={self.token}; Path=/; HttpOnly; SameSite=Strict".encode()
                message = {**message, "headers": [*message.get("headers", []), (b"set-cookie", cookie)]}
            await send(message)

        return await self.app(scope, receive, send_with_cookie)
