"""Nobody from elsewhere: the checks every request passes before the API sees it (plain ASGI).

* Host: the Host header must name this service (the bound address; on loopback also
  `localhost`, `127.0.0.1`, `[::1]`; plus `--allowed-host` names). A page on another site whose
  DNS name was rebound to 127.0.0.1 sends its own name and gets 421.
* Origin: a request that changes something (POST, PUT, PATCH, DELETE) or opens a websocket and
  carries an Origin header (every browser sends one) must come from this service's own origin,
  else 403. Tools without an Origin header (curl, scripts) are not browsers and pass.
* Token: with `--token` (or SEAMSIM_TOKEN) every request except the page shell (`/`, `/static/`)
  needs it: `Authorization: Bearer <token>`, the `seamsim_token` cookie, or `?token=` (which sets
  the cookie, HttpOnly, SameSite=Strict, so the page, its fetches and the live view carry it).
  Binding to anything but loopback without a token is refused at start (Settings).
* Body size: Content-Length over the route's limit -> 413 before reading; a body without one (or
  longer than announced) is counted while it streams and cut off at the limit (BodyTooLarge -> 413).
* Security headers on every response: nosniff, frame options, a Content-Security-Policy per kind
  of page (the page shell; the API docs, which need inline scripts; viser's client, which unpacks
  its own inline script and WebAssembly), no referrer.
"""

from __future__ import annotations

import hmac
import json
from typing import Optional
from urllib.parse import parse_qs, urlsplit

from .settings import LOOPBACK, Settings

TOKEN_COOKIE = "seamsim_token"
MUTATING = {"POST", "PUT", "PATCH", "DELETE"}
PUBLIC_PREFIXES = ("/static/",)
PUBLIC_PATHS = {"/", "/favicon.ico"}
SMALL_BODY = 64 * 1024  # requests that carry no upload

CSP_PAGE = ("default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; "
            "connect-src 'self'; frame-src 'self'; frame-ancestors 'self'; object-src 'none'; base-uri 'none'; "
            "form-action 'self'")
CSP_DOCS = ("default-src 'self'; script-src 'self' 'unsafe-inline'; style-src 'self' 'unsafe-inline'; "
            "img-src 'self' data: blob:; worker-src 'self' blob:; connect-src 'self'; frame-ancestors 'self'; "
            "object-src 'none'; base-uri 'none'")
# viser's client page is one HTML file whose inline script decompresses (WebAssembly zstd) and injects
# the application's script and styles; three.js workers and textures come from blob: and data: URLs
CSP_VIEW = ("default-src 'self'; script-src 'self' 'unsafe-inline' 'unsafe-eval' 'wasm-unsafe-eval' blob:; "
            "style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; font-src 'self' data:; "
            "connect-src 'self' data: blob:; worker-src 'self' blob:; frame-ancestors 'self'; object-src 'none'; "
            "base-uri 'none'")


class BodyTooLarge(Exception):
    def __init__(self, limit: int, size: Optional[int] = None):
        self.limit, self.size = limit, size
        got = f"request body of {size:,} bytes" if size is not None else "request body"
        super().__init__(f"{got} is over the limit of {limit:,} bytes")


def _split_host(value: str) -> tuple[str, Optional[int]]:
    """'Example.org:8000' -> ('example.org', 8000); '[::1]:80' -> ('::1', 80)."""
    value = value.strip().lower()
    if value.startswith("["):
        host, _, rest = value[1:].partition("]")
        port = rest[1:] if rest.startswith(":") else ""
    else:
        host, _, port = value.partition(":")
    return host, int(port) if port.isdigit() and len(port) <= 5 else None


def _headers(scope) -> dict[str, str]:
    out: dict[str, str] = {}
    for k, v in scope.get("headers") or []:
        out.setdefault(k.decode("latin-1").lower(), v.decode("latin-1"))
    return out


def _cookie(header: str, name: str) -> Optional[str]:
    for part in header.split(";"):
        k, _, v = part.strip().partition("=")
        if k == name:
            return v
    return None


class Guard:
    """ASGI middleware in front of the whole app (API, page, docs, live-view proxy)."""

    def __init__(self, app, settings: Settings):
        self.app, self.settings = app, settings
        bound = settings.host.strip("[]").lower()
        names = set(h.lower() for h in settings.allowed_hosts)
        self.any_host = bound in ("0.0.0.0", "::", "") and not names
        names.add(bound)
        if bound in LOOPBACK or not self.any_host:
            names |= LOOPBACK  # a machine may always reach itself
        self.hosts = names
        self.token = settings.token.encode() if settings.token else None

    # ---------------------------------------------------------------- checks
    def host_ok(self, host: Optional[str]) -> bool:
        if host is None:
            return False
        return self.any_host or _split_host(host)[0] in self.hosts

    @staticmethod
    def same_origin(origin: str, host: str, scheme: str) -> bool:
        try:
            o = urlsplit(origin)
        except ValueError:
            return False
        if o.scheme not in ("http", "https", "ws", "wss") or not o.hostname:
            return False
        default = {"http": 80, "https": 443, "ws": 80, "wss": 443}
        o_port = o.port or default[o.scheme]
        h_name, h_port = _split_host(host)
        h_port = h_port or default.get(scheme, 80)
        return o.hostname.lower() == h_name and o_port == h_port

    def token_from(self, headers: dict[str, str], query: str) -> tuple[Optional[bytes], bool]:
        """(token offered, came in the query string)."""
        auth = headers.get("authorization", "")
        if auth.lower().startswith("bearer "):
            return auth[7:].strip().encode(), False
        q = parse_qs(query).get("token")
        if q:
            return q[-1].encode(), True
        c = _cookie(headers.get("cookie", ""), TOKEN_COOKIE)
        return (c.encode() if c else None), False

    def body_limit(self, method: str, path: str, headers: dict[str, str]) -> int:
        s = self.settings
        if method == "POST" and path in ("/api/jobs", "/api/validate"):
            if headers.get("content-type", "").split(";")[0].strip().lower() == "multipart/form-data":
                return s.max_pattern_bytes + s.max_mesh_bytes + 1024 * 1024
            return s.max_pattern_bytes + 1024 * 1024
        return SMALL_BODY

    # ---------------------------------------------------------------- ASGI
    async def __call__(self, scope, receive, send):
        kind = scope["type"]
        if kind not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        headers = _headers(scope)
        path = scope.get("path", "")
        method = scope.get("method", "GET") if kind == "http" else "GET"
        if not self.host_ok(headers.get("host")):
            return await self._deny(kind, receive, send, 421, f"the Host header {headers.get('host')!r} does not name this "
                                                     f"service (bound to {self.settings.host}); use "
                                                     f"http://{self.settings.host}:{self.settings.port}/")
        origin = headers.get("origin")
        if (kind == "websocket" or method in MUTATING) and origin is not None and \
                not self.same_origin(origin, headers["host"], scope.get("scheme", "http")):
            return await self._deny(kind, receive, send, 403, f"cross-origin request from {origin!r} refused")
        set_cookie = None
        if self.token is not None and path not in PUBLIC_PATHS and not path.startswith(PUBLIC_PREFIXES):
            offered, from_query = self.token_from(headers, scope.get("query_string", b"").decode("latin-1"))
            if offered is None or not hmac.compare_digest(offered, self.token):
                return await self._deny(kind, receive, send, 401, "this service needs its token: send `Authorization: "
                                                         "Bearer <token>`, or open the page once as /?token=<token>")
            if from_query:
                set_cookie = offered
        elif self.token is not None and path == "/":
            offered, from_query = self.token_from(headers, scope.get("query_string", b"").decode("latin-1"))
            if from_query and offered is not None and hmac.compare_digest(offered, self.token):
                set_cookie = offered
        if kind == "websocket":
            return await self.app(scope, receive, send)
        limit = self.body_limit(method, path, headers)
        length = headers.get("content-length")
        if length is not None and (not length.isdigit() or int(length) > limit):
            size = int(length) if length.isdigit() else None
            return await self._deny(kind, receive, send, 413 if size is not None else 400,
                                    str(BodyTooLarge(limit, size)) if size is not None else "bad Content-Length")
        seen = 0

        async def counted_receive():
            nonlocal seen
            msg = await receive()
            if msg["type"] == "http.request":
                seen += len(msg.get("body", b""))
                if seen > limit:
                    raise BodyTooLarge(limit)
            return msg

        csp = CSP_VIEW if path.startswith("/view/") else CSP_DOCS if path in ("/docs", "/redoc") else CSP_PAGE

        async def send_with_headers(msg):
            if msg["type"] == "http.response.start":
                hs = list(msg.get("headers") or [])
                present = {k.lower() for k, _ in hs}
                extra = [(b"x-content-type-options", b"nosniff"), (b"x-frame-options", b"SAMEORIGIN"),
                         (b"referrer-policy", b"same-origin"), (b"content-security-policy", csp.encode()),
                         (b"cross-origin-opener-policy", b"same-origin")]
                hs += [(k, v) for k, v in extra if k not in present]
                if set_cookie is not None:
                    hs.append((b"set-cookie", b"%s=%s; Path=/; HttpOnly; SameSite=Strict" % (TOKEN_COOKIE.encode(),
                                                                                           set_cookie)))
                msg = {**msg, "headers": hs}
            await send(msg)

        return await self.app(scope, counted_receive, send_with_headers)

    async def _deny(self, kind: str, receive, send, status: int, detail: str) -> None:
        if kind == "websocket":
            # closing before the handshake is accepted: the server answers HTTP 403
            await receive()  # websocket.connect
            await send({"type": "websocket.close", "code": 1008, "reason": detail[:120]})
            return
        body = json.dumps({"detail": detail}).encode()
        hs = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
              (b"x-content-type-options", b"nosniff")]
        if status == 401:
            hs.append((b"www-authenticate", b'Bearer realm="seamsim"'))
        await send({"type": "http.response.start", "status": status, "headers": hs})
        await send({"type": "http.response.body", "body": body})
