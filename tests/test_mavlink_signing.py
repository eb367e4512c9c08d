"""MAVLink 2 signing keys (gcs.mavlink.signing): forms, errors that never show the key."""
from __future__ import annotations

from pathlib import Path

import pytest

from gcs.mavlink.signing import SigningKeyError, parse_key

KEY_HEX = "ab" * 32


def test_signing_key_forms_and_errors_never_show_the_key(tmp_path):
    assert parse_key(KEY_HEX) == bytes.fromhex(KEY_HEX)
    assert parse_key("0x" + KEY_HEX.upper()) == bytes.fromhex(KEY_HEX)
    (tmp_path / "k.hex").write_text(KEY_HEX + "\n")
    assert parse_key("@" + str(tmp_path / "k.hex")) == bytes.fromhex(KEY_HEX)
    raw = bytes(range(200, 232))
    (tmp_path / "k.bin").write_bytes(raw)
    assert parse_key("@k.bin", base_dir=str(tmp_path)) == raw
    with pytest.raises(SigningKeyError) as e:
        parse_key(KEY_HEX[:-2])
    assert KEY_HEX[:-2] not in str(e.value) and "64 hex digits" in str(e.value)
    with pytest.raises(SigningKeyError, match="cannot read key file"):
        parse_key("@" + str(tmp_path / "missing"))
