"""MAVLink 2 signing keys (32-byte secret). The key is never printed or logged.

Accepted forms (mission ``flight.signing_key`` or ``--signing-key``):
``HEX`` (64 hex digits, optional 0x) or ``@FILE`` (a file holding 64 hex digits or 32 raw bytes;
a relative path in a mission is relative to the mission file).
"""
from __future__ import annotations

import os

from gcs.errors import InputError

__all__ = ["SigningKeyError", "parse_key"]


class SigningKeyError(InputError):
    """Unusable key; the message names where it came from, never the key itself."""


def parse_key(text: str, where: str = "--signing-key", base_dir: str | None = None) -> bytes:
    """Return the 32-byte secret described by ``text`` (see module docstring)."""
    raw = text.strip()
    if raw.startswith("@"):
        path = raw[1:]
        if base_dir and not os.path.isabs(path):
            path = os.path.join(base_dir, path)
        try:
            with open(path, "rb") as fh:
                data = fh.read()
        except OSError as exc:
            raise SigningKeyError(f"{where}: cannot read key file {path}: {exc.strerror or exc}") from None
        stripped = data.strip()
        if len(data) == 32 and not _is_hex(stripped):
            return data
        try:
            raw = stripped.decode("ascii")
        except UnicodeDecodeError:
            raise SigningKeyError(f"{where}: key file {path}: expected 64 hex digits or 32 raw bytes") from None
        where = f"{where} ({path})"
    if raw.lower().startswith("0x"):
        raw = raw[2:]
    if len(raw) != 64 or not _is_hex(raw.encode("ascii", "replace")):
        raise SigningKeyError(f"{where}: expected a 32-byte key as 64 hex digits (or @FILE), got {len(raw)} characters")
    return bytes.fromhex(raw)


def _is_hex(b: bytes) -> bool:
    return len(b) > 0 and all(c in b"0123456789abcdefABCDEF" for c in b)
