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


def test_an_interrupt_before_the_flight_handlers_prints_the_short_summary(tmp_path, monkeypatch, capsys):
    """A signal between the parser and the flight's own handlers (loading the mission, building the
    Flight): exit 130, summary.json says interrupted in the start-up phase, and the summary line is
    printed without a traceback (format_summary once raised KeyError on this short summary)."""
    import importlib
    import json

    import gcs.cli.fly as fly_cli
    parser = importlib.import_module("gcs.cli.main").build_parser()
    args = parser.parse_args(["fly", str(DEMO), "--out", str(tmp_path / "run")])

    class Interrupted:
        def __init__(self, *a, **k):
            raise KeyboardInterrupt

    monkeypatch.setattr(fly_cli, "Flight", Interrupted)
    assert fly_cli.run(args) == 130
    out = capsys.readouterr().out.strip().splitlines()
    assert out[0] == "flight demo-uav: interrupted in the startup phase, before the flight started; nothing armed"
    assert out[1] == f"  run folder: {tmp_path / 'run'}"
    summ = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summ["status"] == "interrupted" and summ["exit_code"] == 130 and summ["armed_at_end"] == []
