#!/usr/bin/env python3
"""QEMU radio check (issue 14): the emulator image under QEMU 7.2 (netduinoplus2), its telemetry
radio UART (UART5, QEMU's fifth -serial) on a TCP socket of its own, the simulator's sensor
streams on three more, and the real `nav-daemon run` with `[telemetry] radio = true` on a pty
(behind stall.py's wire: the link USART is a TCP chardev the runner reads continuously).

A MAVLink 2 parser (pymavlink, MAVLINK20=1) reads the radio socket, the ground station's side:

  1. with the daemon running, it sees the daemon's HEARTBEAT (about 1 Hz) and its 10 Hz messages
     (ATTITUDE), relayed by the MCU from DOWNLINK frames it does not decode;
  2. garbage (random bytes with sensor-, command- and radio-frame lookalikes) written into the radio
     socket goes up the link in UPLINK frames, byte for byte, the daemon counts it as garbage, and
     the sensor frames keep their rate;
  3. after the daemon is stopped (SIGTERM), the radio carries only the MCU's own HEARTBEAT:
     MAV_TYPE_HELICOPTER, custom mode 2 (failsafe), MAV_STATE_CRITICAL, at about 1 Hz, from the
     daemon's system and component ids (7 and 42 here), which the image read from the stream it
     relayed (it is built with 1 and 1).

    python3 tests/qemu/radio.py            # exit status 0 = every asserted check passed

Builds like run.py (whose capture and frame helpers, and stall.py's wire and streamer, it uses).
See docs/firmware.md, "The emulated radio check".
"""
import argparse
import os
import random
import shutil
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
import tty

os.environ["MAVLINK20"] = "1"
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import run as e2e  # noqa: E402  (helpers only, its main() is not run)
import stall  # noqa: E402  (its Wire and --stream mode)
from run import Frame, crc, fifo, parse_frames, quiet, rt_available  # noqa: E402

ROOT, BOARD, ELF = e2e.ROOT, e2e.BOARD, e2e.ELF
# Schedule, capture s (the streamer's clock): the start-up sequencer ends at ~4.8 s.
RELAYED = (8.0, 12.0)      # daemon running, radio quiet: the daemon's stream relayed
GARBAGE = (12.0, 18.0)     # daemon running, garbage written into the radio socket
KILL = 19.0                # SIGTERM to the daemon
OWN = (KILL + 0.5, 26.0)   # the MCU's own heartbeat
STREAM_END = 26.5
GARBAGE_CHUNK, GARBAGE_EVERY_S = 40, 0.020   # 2 000 B/s, a third of a 57600-baud radio
UPLINK_SYNC = b"\xE1\x1E"
SYSTEM_ID, COMPONENT_ID = 7, 42   # the daemon's [telemetry] ids (the image's own default: 1, 1)
PRIO = {"daemon": 30, "wire": 25, "qemu": 20, "streamer": 20, "runner": 10}

# run.py's log() and check() (the latter fills run.py's `results`), and stall.py's process list,
# which its cleanup() kills (stall.run_main, below).
from run import check, log, results  # noqa: E402,F401
procs = stall.procs


def unstuff(p):
    out, esc = bytearray(), False
    for b in p:
        if esc:
            out.append(b ^ 0x20)
            esc = False
        elif b == 0x7D:
            esc = True
        else:
            out.append(b)
    return bytes(out)


def parse_uplinks(chunks):
    """[(t, bytes)] of the link (MCU -> board) -> [(t of the last byte, unstuffed payload)]: every
    UPLINK frame (sync E1 1E, version 1, len <= 64, CRC-16 as the other frames)."""
    buf, times = bytearray(), []
    for t, b in chunks:
        buf += b
        times += [t] * len(b)
    out, i = [], 0
    while i + 6 <= len(buf):
        if buf[i:i + 2] == UPLINK_SYNC and buf[i + 2] == 1 and buf[i + 3] <= 64:
            n = buf[i + 3]
            f = bytes(buf[i:i + 6 + n])
            if len(f) == 6 + n and struct.unpack_from("<H", f, 4 + n)[0] == crc(f[:4 + n]):
                out.append((times[i + 5 + n], unstuff(f[4:4 + n])))
                i += 6 + n
                continue
        i += 1
    return out


def mavlink_messages(chunks):
    """[(t, bytes)] of the radio -> [(t, message)], pymavlink's MAVLink 2 parser (common dialect)."""
    from pymavlink.dialects.v20 import common as mavlink2
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    out = []
    for t, d in chunks:
        for m in parser.parse_buffer(d) or []:
            if m.get_type() != "BAD_DATA":
                out.append((t, m))
    return out


def garbage(rng, n):
    """Random bytes with what a hostile radio might try: sensor, command and radio frame syncs."""
    b = bytearray(rng.randbytes(n))
    for sync in (b"\xA5\x5A\x01", b"\xC3\x3C\x02", b"\x96\x69\x01", b"\xE1\x1E\x01", b"\x7D"):
        at = rng.randrange(0, n - len(sync))
        b[at:at + len(sync)] = sync
    return bytes(b)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--work", default="/tmp/qemu-radio", help="scratch directory (emptied first)")
    ap.add_argument("--no-build", action="store_true", help="use the images and binaries as built")
    ap.add_argument("--no-rt", action="store_true", help="do not use SCHED_FIFO even if allowed")
    ap.add_argument("--seed", type=int, default=14, help="the garbage's random seed")
    ap.add_argument("--elf", default=ELF, help="the image to run (default: the emulator image)")
    args = ap.parse_args()
    W = args.work
    shutil.rmtree(W, ignore_errors=True)
    os.makedirs(W)
    if not args.no_build:
        log("building the emulator image (build-image.sh), heli-sim and nav-daemon (cargo --locked)")
        subprocess.run(["bash", "build-image.sh"], cwd=BOARD, check=True, stdout=subprocess.DEVNULL)
        subprocess.run(["cargo", "build", "--release", "--locked", "-q", "-p", "heli-sim",
                        "-p", "nav-daemon"], cwd=ROOT, check=True)
    if not shutil.which("qemu-system-arm"):
        raise SystemExit("qemu-system-arm not found (apt-get install qemu-system-arm)")
    sim = os.path.join(ROOT, "target", "release", "heli-sim")
    daemon = os.path.join(ROOT, "target", "release", "nav-daemon")
    simdir = os.path.join(W, "sim")
    quiet([sim, "fly", "--scenario", "hover", "--duration", f"{STREAM_END + 1:.0f}", "--out", simdir])
    cap_path = os.path.join(simdir, "pins.cap")

    rt = not args.no_rt and rt_available()
    log("scheduling: " + ("SCHED_FIFO " + str(PRIO) if rt else "normal"))
    if rt:
        fifo(PRIO["runner"])

    # ---- QEMU: link (USART1), IMU, GPS, magnetometer, radio (UART5), in -serial order ------------
    served = [e2e.serial_socket() for _ in range(5)]   # bound here, served by QEMU (run.py)
    link_port, *ports, radio_port = [x.getsockname()[1] for x in served]
    cmd = ["qemu-system-arm", "-M", "netduinoplus2", "-nographic", "-monitor", "none",
           "-semihosting-config", "enable=on,target=native", "-kernel", args.elf]
    for k, x in enumerate(served):
        cmd += e2e.serial_args(x, nodelay=k in (0, 4))   # the link and the radio: nodelay
    qemu = subprocess.Popen(cmd, stdout=open(os.path.join(W, "qemu.raw"), "wb"),
                            stderr=open(os.path.join(W, "qemu.err"), "wb"),
                            pass_fds=[x.fileno() for x in served],
                            preexec_fn=(lambda: fifo(PRIO["qemu"])) if rt else None)
    for x in served:
        x.close()   # QEMU's now
    procs.append(qemu)

    def connect(port):
        for _ in range(200):
            try:
                s = socket.create_connection(("127.0.0.1", port))
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                return s
            except OSError:
                time.sleep(0.05)
        raise SystemExit(f"cannot connect to QEMU's port {port}")

    lk = connect(link_port)
    master, slave = os.openpty()
    tty.setraw(slave)
    pty_path = os.ttyname(slave)
    wire = stall.Wire(lk, master, PRIO["wire"] if rt else 0)
    threading.Thread(target=wire.up_loop, daemon=True).start()
    threading.Thread(target=wire.down_loop, daemon=True).start()
    # The sensor ports are connected by the streamer; QEMU (wait=on) waits for each in turn, so
    # the radio's connection is made from a thread once the streamer has connected the others.
    radio_in = []   # (host t, bytes) the ground station received
    radio_sock = []

    def radio_reader():
        s = connect(radio_port)
        radio_sock.append(s)
        while True:
            try:
                d = s.recv(65536)
            except OSError:
                return
            if not d:
                return
            radio_in.append((time.monotonic(), d))
    threading.Thread(target=radio_reader, daemon=True).start()

    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)   # the daemon's UDP, to nobody else
    sink.bind(("127.0.0.1", 0))
    overlay = os.path.join(W, "radio.toml")
    with open(overlay, "w") as f:
        f.write(f'[telemetry]\nenable = true\nradio = true\nsystem_id = {SYSTEM_ID}\n'
                f'component_id = {COMPONENT_ID}\nendpoint = "udpout:127.0.0.1:{sink.getsockname()[1]}"\n')
    derr_path = os.path.join(W, "daemon.err")
    c = [daemon, "run", "--port", pty_path, "--baud", "230400",
         "--config", os.path.join(ROOT, "config", "paper-heli.toml"), "--config", overlay,
         "--duration-s", f"{STREAM_END + 30:.0f}"]
    if rt:
        c += ["--realtime", str(PRIO["daemon"]), "--mlock"]
    d = subprocess.Popen(c, stdout=subprocess.DEVNULL, stderr=open(derr_path, "w"))
    procs.append(d)
    time.sleep(0.3)

    st = subprocess.Popen([sys.executable, stall.__file__, "--stream", ",".join(map(str, ports)),
                           "--capture", cap_path, "--log", os.path.join(W, "streamer.log"),
                           "--end", repr(STREAM_END), "--prio", str(PRIO["streamer"] if rt else 0)],
                          stdout=subprocess.PIPE, text=True)
    procs.append(st)
    line = st.stdout.readline()
    if not line.startswith("T0 "):
        raise SystemExit(f"streamer did not start: {line!r}")
    t0 = float(line.split()[1])
    log(f"QEMU pid {qemu.pid}, daemon pid {d.pid}; link {link_port}, sensors {ports}, radio {radio_port}")

    def at(ts):
        dt = t0 + ts - time.monotonic()
        if dt > 0:
            time.sleep(dt)

    for _ in range(100):
        if radio_sock:
            break
        time.sleep(0.05)
    else:
        raise SystemExit("the radio socket did not connect")
    rng = random.Random(args.seed)
    written = 0
    at(GARBAGE[0])
    log(f"garbage into the radio: {GARBAGE_CHUNK} B every {GARBAGE_EVERY_S * 1e3:.0f} ms")
    k = 0
    while True:
        nxt = GARBAGE[0] + k * GARBAGE_EVERY_S
        if nxt >= GARBAGE[1]:
            break
        at(nxt)
        radio_sock[0].sendall(garbage(rng, GARBAGE_CHUNK))
        written += GARBAGE_CHUNK
        k += 1
    at(KILL)
    d.send_signal(signal.SIGTERM)
    t_kill = time.monotonic()
    log("SIGTERM to the daemon")
    stall.shut_down(d, st, wire, qemu, rt)
    with open(derr_path) as f:
        daemon_log = f.read()
    return analyse(t0, t_kill, wire.up, radio_in, written, daemon_log)


def analyse(t0, t_kill, up, radio_in, written, daemon_log):
    def win(a, b):
        return t0 + a, t0 + b
    msgs = mavlink_messages(radio_in)
    hb = [(t, m) for t, m in msgs if m.get_type() == "HEARTBEAT"]
    frames = [Frame(t, f) for t, f in parse_frames([(t, b) for t, b, _, _ in up])[0]]

    def hz(ts):
        """Rate from the first to the last of `ts` (a window's edges do not count)."""
        return (len(ts) - 1) / (ts[-1] - ts[0]) if len(ts) > 1 and ts[-1] > ts[0] else 0.0

    # 1. the daemon's stream relayed
    a, b = win(*RELAYED)
    hb_in = [t for t, _ in hb if a <= t < b]
    n_hb = len(hb_in)
    n_att = sum(1 for t, m in msgs if a <= t < b and m.get_type() == "ATTITUDE")
    types = sorted({m.get_type() for t, m in msgs if a <= t < b})
    check("daemon's HEARTBEAT relayed at ~1 Hz", 0.8 <= hz(hb_in) <= 1.2,
          f"{n_hb} in {b - a:.0f} s, {hz(hb_in):.3f} Hz first to last")
    check("daemon's ATTITUDE relayed (10 Hz configured)", n_att / (b - a) >= 8.0,
          f"{n_att} in {b - a:.0f} s ({n_att / (b - a):.1f} Hz); messages seen: {', '.join(types)}")

    # 2. garbage up the link, counted, harmless
    ups = parse_uplinks([(t, bb) for t, bb, _, _ in up])
    uplinked = sum(len(p) for _, p in ups)
    check("garbage written into the radio went up the link in UPLINK frames, byte for byte",
          uplinked == written, f"{uplinked} B in {len(ups)} UPLINK frames, {written} B written")
    line = next((l for l in reversed(daemon_log.splitlines()) if "ground link:" in l), "")
    try:
        tail = line.split("; radio ")[1]
        nums = [int(x) for x in tail.replace(",", " ").split() if x.isdigit()]
        down, dropped, up_b, garb = nums[:4]
    except (IndexError, ValueError):
        down = dropped = up_b = garb = -1
    check("the daemon counted every garbage byte", up_b == uplinked and garb >= written,
          f"daemon: {down} B down, {dropped} dropped, {up_b} B up, {garb} garbage" if line
          else "no 'ground link:' summary in the daemon's log")

    def rate_and_gaps(a, b):
        fr = [f for f in frames if a <= f.t < b]
        gaps = sum((y.seq - x.seq - 1) % 256 for x, y in zip(fr, fr[1:]))
        return len(fr) / (b - a), gaps
    (q_rate, q_gaps), (g_rate, g_gaps) = rate_and_gaps(*win(*RELAYED)), rate_and_gaps(*win(*GARBAGE))
    check("sensor frames keep their rate under radio garbage", g_rate >= 0.95 * q_rate,
          f"{g_rate:.1f} frames/s with garbage, {q_rate:.1f} without; seq gaps {g_gaps} and {q_gaps}")

    # 3. the MCU's own heartbeat once the daemon is silent
    a, b = t_kill + (OWN[0] - KILL), t0 + OWN[1]
    after = [(t, m) for t, m in msgs if t >= t_kill + 0.2]
    own = [(t, m) for t, m in hb if a <= t < b]
    others = sorted({m.get_type() for _, m in after if m.get_type() != "HEARTBEAT"})
    check("after the kill the radio carries heartbeats only", not others and bool(after),
          f"{len(after)} messages after the kill, other types: {others or 'none'}")
    bad = [m for _, m in own if not (m.type == 4 and m.custom_mode == 2 and m.system_status == 5)]
    check("the MCU's own HEARTBEAT at ~1 Hz: helicopter, custom mode 2, MAV_STATE_CRITICAL",
          bool(own) and not bad and 0.8 <= hz([t for t, _ in own]) <= 1.2,
          f"{len(own)} in {b - a:.1f} s, {hz([t for t, _ in own]):.3f} Hz first to last, "
          f"{len(bad)} with other fields; "
          + (f"first {own[0][1].to_dict()}" if own else ""))
    ids = sorted({(m.get_srcSystem(), m.get_srcComponent()) for _, m in own})
    check("the MCU's own HEARTBEAT carries the daemon's ids, read from its stream",
          ids == [(SYSTEM_ID, COMPONENT_ID)], f"{ids} (the daemon's: {(SYSTEM_ID, COMPONENT_ID)})")
    first = next((t for t, _ in hb if t > t_kill), None)
    check("first MCU heartbeat after the kill", first is not None and first - t_kill < 1.5,
          f"{(first - t_kill) * 1e3:.0f} ms after the SIGTERM" if first else "none")
    f_after = [f for f in frames if f.t >= a]
    check("sensor frames go on after the kill", len(f_after) / (b - a) >= 0.95 * q_rate,
          f"{len(f_after) / (b - a):.1f} frames/s")
    failed = [r for r in results if r[1] is False]
    print(f"\nradio check: {len(results) - len(failed)} of {len(results)} passed", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    stall.run_main(main)
