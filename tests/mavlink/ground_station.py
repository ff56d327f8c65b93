#!/usr/bin/env python3
"""A real ground station (pymavlink, MAVLink 2) against the daemon's ground link (issue 14).

    python3 tests/mavlink/ground_station.py            # what tests/run-all.sh runs (~45 s)
    python3 tests/mavlink/ground_station.py --seeds 1,2,3,4 --keep /tmp/gs

1. `heli-sim fly --scenario hover --mavlink udpout:127.0.0.1:PORT`, one flight per seed, all at once
   (each runs at the wall clock's pace): the ground station sees the heartbeat (MAV_TYPE_HELICOPTER,
   the modes), every stream at its rate (±20 %, by the messages' own times and by their arrival),
   values that match the flight's estimate.csv row of the same time (attitude to 0.01°, position
   to 1 cm); it lists the parameters, has a bad value refused (PARAM_VALUE unchanged) and a good
   one taken, sets a stream's interval, requests AUTOPILOT_VERSION, has a set point refused while
   the pilot's switch is in manual, and once the autopilot hovers moves the set point 2 m north and
   1 m east: the estimate goes there (within 0.3 m, mean of the last 3 s) and the true helicopter
   moves at least half as far along the asked move (the truth also moves with the GPS's own slow
   error, which no filter sees: 0.7-1.3 m over the 14 s measured, docs/ground-station.md).
2. `nav-daemon run --port PTY --mavlink ... --mavlink-save FILE`: a flight's recorded sensor frames
   (link.cap) fed into a pty at their recorded pace; the same heartbeat, rate, value and parameter
   checks against the daemon's --estimate CSV, and the parameters written on request
   (MAV_CMD_PREFLIGHT_STORAGE) to a file that holds the change and loads. A second daemon without
   the ground link takes the same frames at the same time: the command latency (frame's last byte
   written to its command's last byte read, matched by seq) of both, the medians within 0.5 ms.
3. Beside them, a third daemon with `[telemetry] signing = true` (a fresh key in an owner-only
   file) takes the first 12 s: the ground station signs (pymavlink's setup_signing) and its
   PARAM_SET is taken, the answers arrive signed; its unsigned PARAM_SET is refused, unanswered,
   the value unchanged, and counted in the daemon's summary.

The last line is 'N passed, M failed'; exit status 0 when nothing failed.
"""
import argparse
import csv
import math
import os
import pty
import select
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
import tty

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
SIM = os.path.join(ROOT, "target", "release", "heli-sim")
DAEMON = os.path.join(ROOT, "target", "release", "nav-daemon")
LINK_TO_BOARD = 16
# The configured rates (config/paper-heli.toml has no [telemetry]: the defaults).
RATES_HZ = {
    "HEARTBEAT": 1.0, "ATTITUDE": 10.0, "ATTITUDE_QUATERNION": 10.0, "LOCAL_POSITION_NED": 10.0,
    "GLOBAL_POSITION_INT": 10.0, "GPS_RAW_INT": 10.0, "SCALED_PRESSURE": 10.0, "HIGHRES_IMU": 10.0,
    "SERVO_OUTPUT_RAW": 10.0, "RC_CHANNELS": 10.0, "ESTIMATOR_STATUS": 10.0, "SYS_STATUS": 10.0,
}
SET_POINT = (2.0, 1.0, -3.0)


class Results:
    def __init__(self):
        self.lock = threading.Lock()
        self.passed, self.failed = 0, []

    def check(self, name, ok, detail=""):
        with self.lock:
            print(f"{'ok  ' if ok else 'FAIL'} {name}{': ' + detail if detail else ''}", flush=True)
            if ok:
                self.passed += 1
            else:
                self.failed.append(name)


class GroundStation:
    """Listens on udpin:127.0.0.1:PORT (the daemon sends there) and keeps every message with its
    arrival time; answers go back to the sender (pymavlink's udpin). It binds a port the kernel
    picks and keeps it (`self.port`): a port found free and released first can be taken by any
    process's socket before the ground station binds it (seen in CI: EADDRINUSE, the cases run
    in parallel)."""

    def __init__(self):
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255,
                                               source_component=190)
        self.port = self.conn.port.getsockname()[1]
        self.msgs = []  # (wall_s, msg)
        self.lock = threading.Lock()
        self.stop = False
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self):
        while not self.stop:
            m = self.conn.recv_match(blocking=True, timeout=0.2)
            if m is not None and m.get_type() != "BAD_DATA":
                with self.lock:
                    self.msgs.append((time.monotonic(), m))

    def of(self, kind, since=0):
        with self.lock:
            return [(t, m) for t, m in self.msgs[since:] if m.get_type() == kind]

    def count(self):
        with self.lock:
            return len(self.msgs)

    def sim_time(self):
        a = self.of("ATTITUDE")
        return a[-1][1].time_boot_ms * 1e-3 if a else -1.0

    def wait(self, pred, timeout_s):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            r = pred()
            if r:
                return r
            time.sleep(0.02)
        return None

    def wait_sim(self, t_s, timeout_s=60):
        return self.wait(lambda: self.sim_time() >= t_s, timeout_s)

    def close(self):
        self.stop = True
        self.thread.join(timeout=2)
        self.conn.close()


def read_csv(path):
    with open(path) as f:
        rows = list(csv.DictReader(f))
    return {round(float(r["t_s"]) * 1000): r for r in rows}


def angle_diff_deg(a, b):
    return (a - b + 180.0) % 360.0 - 180.0


def check_streams(res, name, gs, estimate, t_from_s=1.0):
    """Rates (±20 %) and values against the estimate CSV."""
    for kind, hz in RATES_HZ.items():
        msgs = gs.of(kind)
        if kind == "SCALED_PRESSURE":
            continue  # its interval is changed by the test (checked there)
        times = [m.time_boot_ms * 1e-3 if hasattr(m, "time_boot_ms") else
                 (m.time_usec * 1e-6 if hasattr(m, "time_usec") else None) for _, m in msgs]
        if kind == "HEARTBEAT":
            walls = [t for t, _ in msgs]
            span = walls[-1] - walls[0] if len(walls) > 1 else 0
            rate = (len(walls) - 1) / span if span > 0 else 0
            res.check(f"{name}: HEARTBEAT at {hz} Hz", abs(rate - hz) <= 0.2 * hz, f"{rate:.2f} Hz over {span:.1f} s wall")
            continue
        if all(t is None for t in times):
            # No time of its own (SYS_STATUS): by arrival only, after the first second.
            first = msgs[0][0] if msgs else 0.0
            times = [w - first for w, _ in msgs]
        pairs = [(t, w) for (w, _), t in zip(msgs, times) if t is not None and t >= t_from_s]
        if len(pairs) < 20:
            res.check(f"{name}: {kind} streamed", False, f"{len(pairs)} messages")
            continue
        sim_span = pairs[-1][0] - pairs[0][0]
        wall_span = pairs[-1][1] - pairs[0][1]
        sim_rate = (len(pairs) - 1) / sim_span
        wall_rate = (len(pairs) - 1) / wall_span
        res.check(f"{name}: {kind} at {hz:g} Hz", abs(sim_rate - hz) <= 0.2 * hz and abs(wall_rate - hz) <= 0.2 * hz,
                  f"{sim_rate:.2f} Hz by its times, {wall_rate:.2f} Hz by arrival, {len(pairs)} messages")
    worst_att, worst_pos, matched = 0.0, 0.0, 0
    unmatched = 0
    for kind in ("ATTITUDE", "LOCAL_POSITION_NED"):
        for _, m in gs.of(kind):
            row = estimate.get(m.time_boot_ms)
            if row is None:
                unmatched += 1
                continue
            matched += 1
            if kind == "ATTITUDE":
                d = max(abs(math.degrees(m.roll) - float(row["roll_deg"])),
                        abs(math.degrees(m.pitch) - float(row["pitch_deg"])),
                        abs(angle_diff_deg(math.degrees(m.yaw), float(row["yaw_deg"]))))
                worst_att = max(worst_att, d)
            else:
                d = max(abs(m.x - float(row["x_m"])), abs(m.y - float(row["y_m"])), abs(m.z - float(row["z_m"])))
                worst_pos = max(worst_pos, d)
    res.check(f"{name}: every ATTITUDE/LOCAL_POSITION_NED has its estimate row", matched > 100 and unmatched == 0,
              f"{matched} matched, {unmatched} without a row")
    res.check(f"{name}: attitude matches the estimate to 0.01°", worst_att <= 0.01, f"worst {worst_att:.2e}°")
    res.check(f"{name}: position matches the estimate to 1 cm", worst_pos <= 0.01, f"worst {worst_pos * 100:.2e} cm")
    hb = gs.of("HEARTBEAT")
    res.check(f"{name}: heartbeat is a helicopter", bool(hb) and all(m.type == mavutil.mavlink.MAV_TYPE_HELICOPTER for _, m in hb))


def param_checks(res, name, gs):
    c = gs.conn
    since = gs.count()
    c.mav.param_request_list_send(1, 1)
    got = gs.wait(lambda: len(gs.of("PARAM_VALUE", since)) >= 34 and gs.of("PARAM_VALUE", since), 5)
    values = {m.param_id: m.param_value for _, m in (got or [])}
    res.check(f"{name}: PARAM_REQUEST_LIST lists the table", len(values) == 34 and values.get("CTL_MAX_TILT") == 20.0,
              f"{len(values)} parameters")
    # A bad value (the loader's rule: max_tilt_deg up to 60 or so) is refused: PARAM_VALUE unchanged.
    since = gs.count()
    c.mav.param_set_send(1, 1, b"CTL_MAX_TILT", 200.0, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
    pv = gs.wait(lambda: gs.of("PARAM_VALUE", since), 5)
    text = gs.wait(lambda: gs.of("STATUSTEXT", since), 2)
    res.check(f"{name}: a bad value is refused, PARAM_VALUE unchanged",
              bool(pv) and pv[0][1].param_id == "CTL_MAX_TILT" and pv[0][1].param_value == 20.0
              and bool(text) and "max_tilt_deg" in text[0][1].text,
              f"{pv[0][1].param_value if pv else None}, {text[0][1].text if text else None!r}")
    since = gs.count()
    c.mav.param_set_send(1, 1, b"CTL_MAX_TILT", 25.0, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
    pv = gs.wait(lambda: gs.of("PARAM_VALUE", since), 5)
    res.check(f"{name}: a good value is taken", bool(pv) and abs(pv[0][1].param_value - 25.0) < 1e-4,
              f"{pv[0][1].param_value if pv else None}")
    since = gs.count()
    c.mav.param_request_read_send(1, 1, b"CTL_MAX_TILT", -1)
    pv = gs.wait(lambda: gs.of("PARAM_VALUE", since), 5)
    res.check(f"{name}: PARAM_REQUEST_READ reads it back", bool(pv) and abs(pv[0][1].param_value - 25.0) < 1e-4)
    # AUTOPILOT_VERSION on request.
    since = gs.count()
    c.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
    ack = gs.wait(lambda: gs.of("COMMAND_ACK", since), 5)
    ver = gs.wait(lambda: gs.of("AUTOPILOT_VERSION", since), 2)
    res.check(f"{name}: MAV_CMD_REQUEST_MESSAGE AUTOPILOT_VERSION acknowledged and answered",
              bool(ack) and ack[0][1].result == mavutil.mavlink.MAV_RESULT_ACCEPTED and bool(ver))


def store_check(res, name, gs, saved):
    """MAV_CMD_PREFLIGHT_STORAGE (write): the configuration as the ground left it, in a file the
    daemon's loader takes (CTL_MAX_TILT set to 25 by param_checks)."""
    since = gs.count()
    gs.conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_PREFLIGHT_STORAGE, 0, 1, 0, 0, 0, 0, 0, 0)
    ack = gs.wait(lambda: gs.of("COMMAND_ACK", since), 5)
    done = gs.wait(lambda: [m for _, m in gs.of("STATUSTEXT", since) if "parameters" in m.text], 5)
    res.check(f"{name}: parameters written on request",
              bool(ack) and ack[0][1].result == mavutil.mavlink.MAV_RESULT_ACCEPTED
              and bool(done) and done[0].text == "parameters written", f"{done[0].text if done else None!r}")
    try:
        import tomllib
        with open(saved, "rb") as f:
            tilt = tomllib.load(f)["control"]["max_tilt_deg"]
    except (OSError, KeyError, ValueError) as e:
        tilt = repr(e)
    loads = subprocess.run([DAEMON, "replay", os.path.join(ROOT, "tests", "data", "sample-link.bin"),
                            "--config", saved, "--estimate", os.devnull],
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    res.check(f"{name}: the written file holds the change and loads", tilt == 25.0 and loads.returncode == 0,
              f"max_tilt_deg {tilt}, replay --config exit {loads.returncode}")


def interval_check(res, name, gs):
    """SCALED_PRESSURE to 2 Hz by MAV_CMD_SET_MESSAGE_INTERVAL; its rate over the next 6 s."""
    c = gs.conn
    since = gs.count()
    c.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 29, 500_000, 0, 0, 0, 0, 0)
    ack = gs.wait(lambda: gs.of("COMMAND_ACK", since), 5)
    res.check(f"{name}: SET_MESSAGE_INTERVAL acknowledged", bool(ack) and ack[0][1].result == mavutil.mavlink.MAV_RESULT_ACCEPTED)
    t0 = gs.sim_time()
    gs.wait_sim(t0 + 6.5, 30)
    times = [m.time_boot_ms * 1e-3 for _, m in gs.of("SCALED_PRESSURE") if m.time_boot_ms * 1e-3 > t0 + 0.6]
    rate = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 2 else 0
    res.check(f"{name}: SCALED_PRESSURE at its new 2 Hz", abs(rate - 2.0) <= 0.4, f"{rate:.2f} Hz")


def set_point_send(gs, p):
    mask = 0xFFFF & ~0b111  # position only
    gs.conn.mav.set_position_target_local_ned_send(0, 1, 1, mavutil.mavlink.MAV_FRAME_LOCAL_NED, mask,
                                                    p[0], p[1], p[2], 0, 0, 0, 0, 0, 0, 0, 0)


def fly_case(res, seed, keep, duration_s):
    name = f"sim seed {seed}"
    out = os.path.join(keep, f"fly-{seed}")
    gs = GroundStation()
    port = gs.port
    proc = subprocess.Popen([SIM, "fly", "--scenario", "hover", "--duration", str(duration_s), "--seed", str(seed),
                             "--out", out, "--mavlink", f"udpout:127.0.0.1:{port}"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        if not gs.wait_sim(2.0, 30):
            res.check(f"{name}: telemetry arrives", False)
            return
        param_checks(res, name, gs)
        # On the skids, the pilot's switch in manual: a set point is refused.
        since = gs.count()
        set_point_send(gs, SET_POINT)
        text = gs.wait(lambda: [m for _, m in gs.of("STATUSTEXT", since) if "set point" in m.text], 5)
        res.check(f"{name}: set point refused before the autopilot has the servos",
                  bool(text) and "refused" in text[0].text, f"{text[0].text if text else None!r}")
        interval_check(res, name, gs)
        # The autopilot hovers (custom mode 1), settled: move the set point.
        auto = gs.wait(lambda: [m for _, m in gs.of("HEARTBEAT") if m.custom_mode == 1], 40)
        res.check(f"{name}: heartbeat reports the autonomous hover", bool(auto))
        gs.wait_sim(duration_s - 14.0, 40)
        t_move = gs.sim_time()
        since = gs.count()
        set_point_send(gs, SET_POINT)
        echo = gs.wait(lambda: gs.of("POSITION_TARGET_LOCAL_NED", since), 5)
        res.check(f"{name}: set point accepted in the hover",
                  bool(echo) and abs(echo[0][1].x - SET_POINT[0]) < 1e-6 and abs(echo[0][1].y - SET_POINT[1]) < 1e-6,
                  f"at {t_move:.1f} s")
        proc.wait(timeout=duration_s + 60)
    finally:
        if proc.poll() is None:
            proc.kill()
        gs.close()
    res.check(f"{name}: the flight ran", proc.returncode == 0, f"exit {proc.returncode}")
    estimate = read_csv(os.path.join(out, "estimate.csv"))
    check_streams(res, name, gs, estimate)
    # The helicopter went there: the estimate (what the controller holds) and the truth.
    with open(os.path.join(out, "truth.csv")) as f:
        truth = [(float(r["t_true_s"]), float(r["x_m"]), float(r["y_m"])) for r in csv.DictReader(f)]
    est = [(float(r["t_s"]), float(r["x_m"]), float(r["y_m"])) for r in estimate.values()]

    def mean(rows, a, b):
        sel = [(x, y) for t, x, y in rows if a <= t < b]
        return (sum(x for x, _ in sel) / len(sel), sum(y for _, y in sel) / len(sel)) if sel else (math.nan, math.nan)

    end = max(t for t, _, _ in est)
    ex, ey = mean(est, end - 3.0, end)
    err = math.hypot(ex - SET_POINT[0], ey - SET_POINT[1])
    res.check(f"{name}: the estimate went to the set point", err <= 0.3, f"{err:.2f} m off (mean of the last 3 s)")
    bx, by = mean(truth, t_move - 3.0, t_move)
    ax, ay = mean(truth, end - 3.0, end)
    moved = (ax - bx, ay - by)
    mb = mean(est, t_move - 3.0, t_move)
    want = (SET_POINT[0] - mb[0], SET_POINT[1] - mb[1])
    d = math.hypot(moved[0] - want[0], moved[1] - want[1])
    along = (moved[0] * want[0] + moved[1] * want[1]) / math.hypot(*want)
    res.check(f"{name}: the true helicopter moved with it", along >= 0.5 * math.hypot(*want),
              f"moved {moved[0]:.2f} N {moved[1]:.2f} E for {want[0]:.2f} N {want[1]:.2f} E asked: {along:.2f} m "
              f"along it, {d:.2f} m off (the GPS error's own drift)")


def capture_records(path):
    """(t_ns, bytes) of the MCU → board records of a capture (docs/capture-format.md)."""
    with open(path, "rb") as f:
        data = f.read()
    (header_len,) = struct.unpack_from("<H", data, 10)
    at, out = header_len, []
    while at + 11 <= len(data):
        t_ns, source, length = struct.unpack_from("<QBH", data, at)
        if source == LINK_TO_BOARD:
            out.append((t_ns, data[at + 11: at + 11 + length]))
        at += 11 + length
    return out


def percentile(values, q):
    v = sorted(values)
    return v[min(len(v) - 1, int(q * len(v)))] if v else math.nan


def feed_pty(master, records, on_time=None):
    """Writes the MCU → board records at their recorded pace; returns the command latencies, s:
    from a sensor frame's last byte written to its command's last byte read (matched by seq)."""
    sent_at, latencies = {}, []
    start = time.monotonic()
    written = bytearray()
    back = bytearray()

    def read_back():
        back.extend(os.read(master, 65536))
        while len(back) >= 21:
            k = back.find(b"\xc3\x3c")
            if k < 0:
                del back[:-1]
                return
            del back[:k]
            if len(back) < 21:
                return
            t = sent_at.pop(back[3], None)
            if t is not None:
                latencies.append(time.monotonic() - t)
            del back[:21]

    for t_ns, payload in records:
        while True:
            ahead = t_ns * 1e-9 - (time.monotonic() - start)
            if ahead <= 0:
                break
            r, _, _ = select.select([master], [], [], min(ahead, 0.01))
            if r:
                read_back()
        os.write(master, payload)
        before = len(written) // 116
        written.extend(payload)
        if len(written) // 116 > before:
            frame = written[(len(written) // 116 - 1) * 116:]
            sent_at[frame[3]] = time.monotonic()
        if on_time:
            on_time(t_ns * 1e-9)
    end = time.monotonic() + 0.5
    while time.monotonic() < end:
        r, _, _ = select.select([master], [], [], 0.05)
        if r:
            read_back()
    return latencies


def pty_case(res, keep, records, out, telemetry, latency):
    name = "nav-daemon run on a pty" + ("" if telemetry else " (no telemetry)")
    master, slave = pty.openpty()
    tty.setraw(slave)
    gs = GroundStation() if telemetry else None
    port = gs.port if gs else None
    tag = "mavlink" if telemetry else "plain"
    est_path = os.path.join(out, f"daemon-estimate-{tag}.csv")
    saved = os.path.join(out, "saved.toml")
    cmd = [DAEMON, "run", "--port", os.ttyname(slave), "--config", os.path.join(out, "daemon.toml"),
           "--estimate", est_path]
    if telemetry:
        cmd += ["--mavlink", f"udpout:127.0.0.1:{port}", "--mavlink-save", saved]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            env={**os.environ, "RUST_LOG": "info"})
    log = []
    drain = threading.Thread(target=lambda: log.extend(proc.stderr), daemon=True)
    drain.start()
    started = []

    def on_time(t_s):
        if telemetry and not started and t_s > 4.0:
            started.append(True)
            threading.Thread(target=lambda: (param_checks(res, name, gs), store_check(res, name, gs, saved)),
                             daemon=True).start()

    try:
        time.sleep(0.3)
        latency[tag] = feed_pty(master, records, on_time)
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
        if gs:
            gs.close()
        drain.join(timeout=2)
        os.close(master)
        os.close(slave)
    if not telemetry:
        return
    text = b"".join(log).decode(errors="replace")
    summary = [line for line in text.splitlines() if "ground link:" in line]
    res.check(f"{name}: the daemon's summary counts the ground link", bool(summary), summary[-1] if summary else text[-500:])
    check_streams(res, name, gs, read_csv(est_path))


def signed_case(res, records, out, run_s=12.0):
    """`[telemetry] signing = true` (a key file, owner-only): a signed ground station's PARAM_SET is
    taken and every answer reaches it signed (pymavlink with a key refuses unsigned messages); the
    same ground station's unsigned PARAM_SET is refused, unanswered, the value unchanged, and
    counted in the daemon's summary. The first `run_s` of the recorded flight."""
    name = "nav-daemon run, signing on"
    key = os.urandom(32)
    key_path = os.path.join(out, "mavlink.key")
    with open(key_path, "w") as f:
        f.write(key.hex() + "\n")
    os.chmod(key_path, 0o600)
    layer = os.path.join(out, "signing.toml")
    with open(layer, "w") as f:
        f.write(f'[telemetry]\nsigning = true\nsigning_key_file = "{key_path}"\nsigning_link_id = 1\n')
    master, slave = pty.openpty()
    tty.setraw(slave)
    gs = GroundStation()
    port = gs.port
    gs.conn.setup_signing(key, sign_outgoing=True, link_id=0)
    cmd = [DAEMON, "run", "--port", os.ttyname(slave), "--config", os.path.join(out, "daemon.toml"),
           "--config", layer, "--estimate", os.devnull, "--mavlink", f"udpout:127.0.0.1:{port}"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            env={**os.environ, "RUST_LOG": "info"})
    log = []
    drain = threading.Thread(target=lambda: log.extend(proc.stderr), daemon=True)
    drain.start()
    started = []

    def checks():
        c = gs.conn
        hb = gs.wait(lambda: gs.of("HEARTBEAT"), 3)
        res.check(f"{name}: heartbeats arrive signed and verified (pymavlink refuses unsigned ones)",
                  bool(hb) and all(m.get_signed() for _, m in hb))
        since = gs.count()
        c.mav.param_set_send(1, 1, b"CTL_MAX_TILT", 25.0, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
        pv = gs.wait(lambda: gs.of("PARAM_VALUE", since), 3)
        res.check(f"{name}: a signed PARAM_SET is taken", bool(pv) and abs(pv[0][1].param_value - 25.0) < 1e-4
                  and pv[0][1].get_signed(),
                  f"{pv[0][1].param_value if pv else None}")
        c.mav.signing.sign_outgoing = False
        since = gs.count()
        c.mav.param_set_send(1, 1, b"CTL_MAX_TILT", 30.0, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
        pv = gs.wait(lambda: gs.of("PARAM_VALUE", since), 1.5)
        c.mav.signing.sign_outgoing = True
        since = gs.count()
        c.mav.param_request_read_send(1, 1, b"CTL_MAX_TILT", -1)
        back = gs.wait(lambda: gs.of("PARAM_VALUE", since), 3)
        res.check(f"{name}: an unsigned PARAM_SET is refused, unanswered, the value unchanged",
                  not pv and bool(back) and abs(back[0][1].param_value - 25.0) < 1e-4,
                  f"answered {bool(pv)}, read back {back[0][1].param_value if back else None}")

    def on_time(t_s):
        if not started and t_s > 3.0:
            started.append(threading.Thread(target=checks, daemon=True))
            started[0].start()

    try:
        time.sleep(0.3)
        feed_pty(master, [r for r in records if r[0] < run_s * 1e9], on_time)
        if started:
            started[0].join(timeout=10)
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
        gs.close()
        drain.join(timeout=2)
        os.close(master)
        os.close(slave)
    text = b"".join(log).decode(errors="replace")
    summary = [line for line in text.splitlines() if "ground link:" in line]
    res.check(f"{name}: the daemon counts the unsigned message refused",
              bool(summary) and "signing refused 1 unsigned" in summary[-1],
              summary[-1] if summary else text[-500:])


def pty_cases(res, keep, duration_s):
    """The same recorded flight into two daemons at once, with and without the ground link: the
    ground link's checks, and the command latency of both."""
    out = os.path.join(keep, "pty")
    subprocess.run([SIM, "fly", "--scenario", "hover", "--duration", str(duration_s), "--seed", "5", "--out", out],
                   check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    records = capture_records(os.path.join(out, "link.cap"))
    latency = {}
    jobs = [threading.Thread(target=pty_case, args=(res, keep, records, out, t, latency)) for t in (True, False)]
    # The signed run, beside the pair: no extra wall time (12 s of the 25 s flight).
    jobs.append(threading.Thread(target=signed_case, args=(res, records, out)))
    for j in jobs:
        j.start()
    for j in jobs:
        j.join()
    lat = {k: (percentile(v, 0.5) * 1e3, percentile(v, 0.99) * 1e3, len(v)) for k, v in latency.items()}
    with_, without = lat.get("mavlink"), lat.get("plain")
    ok = bool(with_ and without) and with_[2] > 1000 and without[2] > 1000 and with_[0] <= without[0] + 0.5
    res.check("nav-daemon run on a pty: command latency with the ground link as without (median within 0.5 ms)", ok,
              f"with: p50 {with_[0]:.2f} ms, p99 {with_[1]:.2f} ms ({with_[2]} commands); "
              f"without: p50 {without[0]:.2f} ms, p99 {without[1]:.2f} ms ({without[2]} commands)"
              if with_ and without else str(lat))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--duration-s", type=float, default=40.0)
    ap.add_argument("--keep", help="directory for the flights (default: a temporary one)")
    args = ap.parse_args()
    subprocess.run(["cargo", "build", "--release", "--locked", "-q", "-p", "heli-sim", "-p", "nav-daemon"],
                   cwd=ROOT, check=True)
    keep = args.keep or tempfile.mkdtemp(prefix="heli-gs-")
    os.makedirs(keep, exist_ok=True)
    res = Results()
    t0 = time.monotonic()
    jobs = [threading.Thread(target=fly_case, args=(res, int(s), keep, args.duration_s)) for s in args.seeds.split(",")]
    jobs.append(threading.Thread(target=pty_cases, args=(res, keep, 25.0)))
    for j in jobs:
        j.start()
    for j in jobs:
        j.join()
    if args.keep or res.failed:
        print(f"{time.monotonic() - t0:.0f} s wall; flights in {keep}")
    else:
        shutil.rmtree(keep, ignore_errors=True)
        print(f"{time.monotonic() - t0:.0f} s wall")
    if res.failed:
        print("failed: " + "; ".join(res.failed))
    print(f"{res.passed} passed, {len(res.failed)} failed")
    return 1 if res.failed else 0


if __name__ == "__main__":
    sys.exit(main())
