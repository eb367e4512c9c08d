"""Fault injection, garbage input, MAVLink signing and the shared link."""
import random
import socket
import time

import pytest
from pymavlink.dialects.v20 import common as M

from gcs.mavlink import px4 as pm
from gcs.cli.fleet_process import FleetProcess
from mavclient import Client, client_for

pytestmark = pytest.mark.e2e

ARM = M.MAV_CMD_COMPONENT_ARM_DISARM
KEY_HEX = "11" * 16 + "22" * 16


def poll_all(clients, seconds, on_msg):
    """Receive from several clients for ``seconds``: on_msg(k, msg, t)."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        got = False
        for k, c in enumerate(clients):
            while True:
                m = c.conn.recv_match(blocking=False)
                if m is None:
                    break
                got = True
                on_msg(k, m, time.monotonic())
        if not got:
            time.sleep(0.003)


def test_each_fault_kind(tmp_path):
    faults = tmp_path / "faults.yaml"
    faults.write_text(
        "vehicles:\n"
        "  - {sysid: 1, loss_pct: 50}\n"
        "  - {sysid: 2, latency_ms: 300}\n"
        "  - {sysid: 3, link_cut: [5.0, 7.0]}\n"
        "  - {sysid: 4, refuse_arm: true}\n"
        "  - {name: uav5, reboot_at: 5.5}\n")
    with FleetProcess(["--count", "5", "--faults", str(faults), "--reboot-duration", "1.5",
                                                      "--seed", "7"], arm_delay=0.0) as f:
        cs = [client_for(f, i) for i in range(5)]
        try:
            for k, c in enumerate(cs):
                if k != 2 and k != 0:
                    assert c.heartbeat(k + 1, 3.0) is not None
            # 4: refuses to arm, says so, and SYS_STATUS does not report armable
            ack = cs[3].command(4, ARM, 1)
            assert ack is not None and ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED
            assert cs[3].wait_text(lambda t: "Arming denied" in t, 2.0)
            ss = cs[3].wait_type("SYS_STATUS", 2.0)
            assert not ss.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
            # 5: arm before the reboot so we can see it come back disarmed
            ack = cs[4].command(5, ARM, 1)
            assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
            # 2: latency applies both ways -> round trip >= 0.6 s
            t0 = time.monotonic()
            ack = cs[1].command(2, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION, timeout=3.0)
            rtt = time.monotonic() - t0
            assert ack is not None and 0.55 < rtt < 1.5
            # observe all for a while
            times = {k: [] for k in range(5)}
            boot_ms = []
            armed5 = []

            def on_msg(k, m, t):
                if m.get_type() == "LOCAL_POSITION_NED":
                    times[k].append(t)
                    if k == 4:
                        boot_ms.append((t, m.time_boot_ms))
                if m.get_type() == "HEARTBEAT" and k == 4:
                    armed5.append((t, bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)))
            # the set-up above takes ~2-3 s after fleet start, before the cut (5 s) and reboot (5.5 s)
            poll_all(cs, 8.0, on_msg)
            # 1: ~50 % of 30 Hz over 8 s (240 sent)
            n1 = len(times[0])
            assert 80 < n1 < 160, n1
            # 3: one gap of ~2 s (the cut), otherwise regular
            gaps = [b - a for a, b in zip(times[2], times[2][1:])]
            assert max(gaps) == pytest.approx(2.0, abs=0.35)
            assert sorted(gaps)[-2] < 0.3
            # 2: unaffected rate despite latency
            assert len(times[1]) > 200
            # 5: silent ~1.5 s, then boots again disarmed with time_boot_ms restarted
            gaps5 = [b - a for a, b in zip(times[4], times[4][1:])]
            assert max(gaps5) == pytest.approx(1.5, abs=0.35)
            drops = [b[1] < a[1] for a, b in zip(boot_ms, boot_ms[1:])]
            assert any(drops)
            assert armed5[0][1] is True and armed5[-1][1] is False
        finally:
            for c in cs:
                c.close()
        assert f.stop() == 0


def test_loss_and_latency_options_for_all():
    with FleetProcess(["--count", "2", "--latency", "200", "--loss", "0"], arm_delay=0.0) as f:
        for i in range(2):
            with client_for(f, i) as c:
                assert c.heartbeat(i + 1, 3.0)
                t0 = time.monotonic()
                ack = c.command(i + 1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
                assert ack is not None and time.monotonic() - t0 > 0.35


def _frame(mav, msg):
    return bytearray(msg.pack(mav))


def test_garbage_does_not_crash():
    with FleetProcess(["--count", "2"], arm_delay=0.0) as f, client_for(f, 0) as c:
        assert c.heartbeat(1, 3.0)
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        rng = random.Random(3)
        good = _frame(c.mav, M.MAVLink_command_long_message(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0))
        bad_crc = bytearray(good)
        bad_crc[-1] ^= 0xFF
        truncated = good[: len(good) // 2]
        wrong_len = bytearray(good)
        wrong_len[1] = 200  # payload length field lies
        unknown = bytearray(good)
        unknown[7:10] = (54321).to_bytes(3, "little")  # unknown message id
        samples = [b"", b"\x00", b"\xfd", b"\xfe" * 300, bytes(rng.getrandbits(8) for _ in range(1400)),
                   bytes(bad_crc), bytes(truncated), bytes(wrong_len), bytes(unknown),
                   bytes(truncated) + bytes(good)[:3], b"\xfd\xff" + b"\x00" * 60000]
        for _ in range(200):
            samples.append(bytes(rng.getrandbits(8) for _ in range(rng.randrange(1, 300))))
        for port in (f.port(0), f.port(1)):
            for data in samples:
                s.sendto(data, ("127.0.0.1", port))
        # the bad-CRC arm command must not have armed it
        time.sleep(0.3)
        hb = c.heartbeat(1, 3.0)
        assert hb is not None and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        # still answers a good command
        ack = c.command(1, ARM, 1)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        with client_for(f, 1) as c1:
            assert c1.heartbeat(2, 3.0)
        s.close()
        assert f.proc.poll() is None
        assert f.stop() == 0
        assert "Traceback" not in f.stderr


def test_signing(tmp_path):
    keyfile = tmp_path / "key.hex"
    keyfile.write_text(KEY_HEX + "\n")
    key = bytes.fromhex(KEY_HEX)
    with FleetProcess(["--count", "1", "--signing-key", "@" + str(keyfile)], arm_delay=0.0) as f:
        with Client(f.port(0)) as plain:
            hb = plain.heartbeat(1, 3.0)
            assert hb is not None and hb.get_header().incompat_flags & M.MAVLINK_IFLAG_SIGNED  # vehicle signs
            # unsigned commands are ignored: no ack, not armed
            assert plain.command(1, ARM, 1, timeout=1.0) is None
            plain.close()
        with Client(f.port(0), signing_key=bytes(32)) as wrong:
            # a forged frame on the good client's stream (same link id 0, sysid, compid)
            # with a far-future timestamp must not lock the good client out
            wrong.mav.signing.link_id = 0
            wrong.mav.signing.timestamp += 10 ** 12
            assert wrong.command(1, ARM, 1, timeout=1.0) is None
        with Client(f.port(0), signing_key=key) as good:
            good.mav.signing.link_id = 0
            ack = good.command(1, ARM, 1)
            assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
            ack = good.command(1, M.MAV_CMD_NAV_TAKEOFF)
            assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
            assert good.wait(lambda m: m.z < -2.0, 12.0, ("LOCAL_POSITION_NED",))   # PX4 SIH's takeoff: ~7 s
        # an unsigned force-disarm and unsigned setpoints do nothing: it keeps flying
        with Client(f.port(0)) as plain:
            plain.mav.command_long_send(1, 1, ARM, 0, 0, 21196, 0, 0, 0, 0, 0)
            plain.stream_for(1.0, lambda: plain.velocity_setpoint(1, 5.0, 0, 0))
            plain.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, pm.OFFBOARD.custom_mode)
            plain.stream_for(1.5, lambda: plain.velocity_setpoint(1, 5.0, 0, 0))
            hb = plain.last[(1, "HEARTBEAT")]
            lp = plain.last[(1, "LOCAL_POSITION_NED")]
            assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
            assert hb.custom_mode == pm.HOLD.custom_mode
            # not flying the 5 m/s: Hold's reported velocity is only PX4 SIH's estimator wander (up to
            # ~0.4 m/s RMS per axis in the first seconds after lift-off)
            assert abs(lp.vx) < 1.5 and lp.z < -2.0


def test_unsigned_accepted_without_key():
    with FleetProcess(["--count", "1"], arm_delay=0.0) as f, client_for(f, 0) as c:
        hb = c.heartbeat(1, 3.0)
        assert hb is not None and not hb.get_header().incompat_flags & M.MAVLINK_IFLAG_SIGNED
        ack = c.command(1, ARM, 1)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED


def test_shared_link_routes_by_target_system():
    with FleetProcess(["--count", "3"], arm_delay=0.0, shared=True) as f:
        with Client(f.port(0)) as c:
            seen = set()
            c.wait(lambda m: seen.add(m.get_srcSystem()) or len(seen) == 3, 4.0, ("HEARTBEAT",))
            assert seen == {1, 2, 3}
            # a command to sysid 2 is answered by 2 only
            c.mav.command_long_send(2, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)
            acks = []
            c.wait(lambda m: acks.append(m) and False, 1.0, ("COMMAND_ACK",))
            assert [a.get_srcSystem() for a in acks] == [2]
            armed = {}
            c.wait(lambda m: armed.__setitem__(m.get_srcSystem(), bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED))
                   or len(armed) == 3, 3.0, ("HEARTBEAT",))
            assert armed == {1: False, 2: True, 3: False}
            # target_system 0 = every vehicle
            c.mav.param_request_read_send(0, 0, b"MIS_TAKEOFF_ALT", -1)
            who = set()
            c.wait(lambda m: m.param_id == "MIS_TAKEOFF_ALT" and who.add(m.get_srcSystem()) or len(who) == 3,
                   2.0, ("PARAM_VALUE",))
            assert who == {1, 2, 3}
            # telemetry of each vehicle is in its own local frame (own origin)
            lps = {}
            c.wait(lambda m: lps.__setitem__(m.get_srcSystem(), m) or len(lps) == 3, 2.0, ("LOCAL_POSITION_NED",))
            assert all(abs(m.x) < 1e-6 and abs(m.y) < 1e-6 for m in lps.values())
            gps = {}
            c.wait(lambda m: gps.__setitem__(m.get_srcSystem(), m) or len(gps) == 3, 2.0, ("GLOBAL_POSITION_INT",))
            assert len({(g.lat, g.lon) for g in gps.values()}) == 3  # 5 m grid: distinct homes
