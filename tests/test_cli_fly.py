"""tvgf fly's options (gcs.cli.fly): URL syntax, PX4 SITL default ports, overrides."""
from __future__ import annotations

from pathlib import Path

import pytest

from gcs.bridge.link import LinkError, check_url
from gcs.errors import InputError
from gcs.mission.loader import load_mission

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "missions" / "demo-uav.yaml"


def test_url_syntax():
    for ok in ("udpin:0.0.0.0:14540", "udpout:127.0.0.1:14580", "tcp:127.0.0.1:5760", "/dev/ttyUSB0:57600"):
        assert check_url(ok) == ok
    for bad, why in (("udpin:127.0.0.1:70000", "1..65535"), ("localhost:14540", "expected udpin"),
                     ("udpin:14540", "expected udpin")):
        with pytest.raises(LinkError, match=why):
            check_url(bad)


def test_default_urls_follow_px4_sitl_ports_and_overrides():
    from gcs.cli.fly import resolve_urls
    ms = load_mission(DEMO)
    u = resolve_urls(ms, [], 14540)
    assert u["F1"] == "udpin:127.0.0.1:14540" and u["L3"] == "udpin:127.0.0.1:14552"   # sysid 13
    u = resolve_urls(ms, ["F2=udpin:127.0.0.1:30000", "12=tcp:127.0.0.1:5760", "udpin:127.0.0.1:14550"], 14540)
    assert u["F2"] == "udpin:127.0.0.1:30000" and u["L2"] == "tcp:127.0.0.1:5760" and u["F1"] == "udpin:127.0.0.1:14550"
    with pytest.raises(InputError, match="F9 .sysid 9.*expected udpin"):
        resolve_urls(ms, ["F9=nonsense"], 14540)
