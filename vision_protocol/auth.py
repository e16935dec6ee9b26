"""HMAC-SHA256 challenge-response for ``hello``/``auth`` (docs/vision_protocol.md §5).

Why mutual: Cognex native mode sends user and password in plaintext over telnet; here the token
never crosses the wire. Each side sends a fresh 32-byte nonce; the server proves it knows the
token (``server_proof``) before the client reveals anything derived from it for this session,
and the client answers with ``client_proof``. Both MACs cover both nonces, with a role label, so
a proof cannot be replayed or reflected.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets

SCHEME = "hmac-sha256"
NONCE_BYTES = 32


def new_nonce() -> str:
    return secrets.token_hex(NONCE_BYTES)


def _mac(token: str | bytes, role: str, server_nonce: str, client_nonce: str) -> str:
    key = token.encode("utf-8") if isinstance(token, str) else token
    msg = f"AIMV-auth-v1|{role}|{server_nonce}|{client_nonce}".encode("ascii")
    return hmac.new(key, msg, hashlib.sha256).hexdigest()


def server_proof(token: str | bytes, server_nonce: str, client_nonce: str) -> str:
    return _mac(token, "server", server_nonce, client_nonce)


def client_proof(token: str | bytes, server_nonce: str, client_nonce: str) -> str:
    return _mac(token, "client", server_nonce, client_nonce)


def verify(expected: str, got: object) -> bool:
    return isinstance(got, str) and hmac.compare_digest(expected.encode(), got.encode("utf-8", "replace"))


def valid_nonce(n: object) -> bool:
    return (isinstance(n, str) and 32 <= len(n) <= 128
            and all(c in "0123456789abcdef" for c in n))
