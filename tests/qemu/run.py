#!/usr/bin/env python3
"""Emulated end-to-end test: the real emulator firmware image under QEMU (netduinoplus2), fed the
simulator's sensor byte streams over loopback TCP, talking to the real `nav-daemon run` over a pty.

    python3 tests/qemu/run.py            # from anywhere; exit status 0 = every asserted check passed

It builds what it needs (`firmware-mcu/board/build-image.sh`, `cargo build --release --locked -p
heli-sim -p nav-daemon`), makes the capture with `heli-sim fly`, replays the same capture on the host
(`heli-sim replay`, as QEMU sees it: no barometer, no pilot PWM, gear switches closed) as the
reference for the estimate, then runs QEMU, the streamer and the daemon under SCHED_FIFO when the
host allows it (root or CAP_SYS_NICE; `--no-rt` to compare). Every host-dependent bound is derived
from quantities measured in the same run and printed with them. See docs/firmware.md, "The emulated
end-to-end test".
"""
import argparse
import binascii
import bisect
import csv
import math
import os
import pickle
import re
import shutil
import signal
import socket
import struct
import subprocess
import sys
import threading
import time

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
BOARD = os.path.join(ROOT, "firmware-mcu", "board")
ELF = os.path.join(BOARD, "images", "firmware-board-emulator.elf")
FRAME_LEN, CMD_LEN = 116, 21
# Command frame (docs/protocol.md, version 2): seq at 3, the answered frame's imu_mcu_time_us at 4,
# mode at 8, the 5 servo widths at 9. The MCU applies a command only within CMD_MAX_AGE_S of that
# time (its clock), and keeps the last SENT_FRAMES_KEPT frames it sent to match it against.
CMD_SEQ, CMD_TIME, CMD_MODE, CMD_SERVO = 3, 4, 8, 9
CMD_MAX_AGE_S = 0.040
SENT_FRAMES_KEPT = 16
PERIOD_S = 1 / 75
NAVSOL_LEN = 60

# Timeline, seconds of capture time from the start of the stream.
WINDOW = (6.0, 26.0)          # steady-state checks (after the 4.8 s start-up sequencer)
EST_WINDOW = (10.0, 26.0)     # estimate vs truth (after the filter settled)
GPS_GARBAGE_AT = 12.225       # between two NAV-SOL messages (0.1 + 0.25 k)
LINK_GARBAGE_AT = 16.3
KILL_AFTER = 26.0             # first daemon flush after this, between two frames -> SIGKILL
RESTART_AFTER_KILL = 2.0
STREAM_END = 43.5
GPS_GARBAGE = bytes([0x00, 0x11, 0x22, 0x33, 0x44, 0x55, 0x66, 0x77, 0x88, 0x99, 0xAA, 0xBB,
                     0xCC, 0xDD, 0xEE, 0xFF, 0x01, 0x02, 0x03, 0x04])          # 20 B, no 0xB5
LINK_GARBAGE = bytes(range(0x40, 0x40 + 23))                               # 23 B, no 0xC3
# Character times (10 bits at 8N1) a framer with `set_baud` subtracts from a first byte's interrupt
# time; QEMU hands bytes over without baud timing (see BOARD_SUBTRACTS_CHAR_TIME).
CHAR_US = {0: 10e6 / 38400, 1: 10e6 / 9600, 2: 10e6 / 19200}
# SCHED_FIFO priorities (when the host allows it): the daemon above QEMU (it answers each frame
# within 3 frame periods), the streamer at QEMU's priority (so its wake-up lateness, the scheduling
# probe, is what QEMU's threads see), the runner's own threads (kill, link garbage, pty reader) below.
PRIO = {"daemon": 30, "qemu": 20, "streamer": 20, "runner": 10}
# Estimate vs the host replay of the same capture: RMS may exceed the replay's by at most this.
EST_MARGIN = {"roll": 0.3, "pitch": 0.3, "yaw": 0.6, "pos_h": 0.3, "pos_v": 0.3}
# The emulator image does not correct first-byte times for the character time (clocks::
# CORRECT_RECEPTION_TIME: QEMU delivers bytes without baud timing; the hardware image does): were it
# to, the offsets in emulation would shift by -(char time of the sensor - char time of the IMU).
BOARD_SUBTRACTS_CHAR_TIME = False
UART_GAP_MIN_MS = 4.0         # clocks::UART_GAP_MIN_US of the emulator build: a longer delivery stall cuts a message

procs = []          # every process we start (killed by pid at exit)
results = []        # (name, ok or None for "not asserted", figure)
WORK = ["/tmp/qemu-e2e"]


def log(msg):
    print(f"[{time.monotonic() - T_START:7.2f}] {msg}", flush=True)


def check(name, ok, figure):
    results.append((name, ok, figure))
    tag = {True: "PASS", False: "FAIL", None: "INFO (not asserted)"}[ok]
    print(f"{tag:20s} {name}: {figure}", flush=True)


def crc(b):
    return binascii.crc_hqx(bytes(b), 0xFFFF)


def serial_socket():
    """A TCP socket bound to a port the kernel picks on 127.0.0.1, for QEMU to serve one of its
    -serial lines on (`serial_args`; QEMU inherits it: Popen(pass_fds=...)); its port is
    `.getsockname()[1]`. The port is ours from the bind on: one found free and released first
    could be taken by another process before QEMU bound it. Not listening: QEMU listens on it when
    it reaches that -serial, as with `tcp:HOST:PORT,server=on`, so a connection is refused until
    QEMU waits for it."""
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    return s


def serial_args(sock, nodelay=False):
    """QEMU's arguments for a -serial served on `sock` (`serial_socket`), waiting at start-up for
    its connection (wait=on). QEMU creates every -chardev before any plain -serial (`-serial pty`),
    so a runner's other lines must be -chardevs too, for QEMU to open them in -serial order."""
    fd = sock.fileno()
    opts = f"socket,id=tcp{fd},fd={fd},server=on,wait=on" + (",nodelay=on" if nodelay else "")
    return ["-chardev", opts, "-serial", f"chardev:tcp{fd}"]


def read_capture(path):
    d = open(path, "rb").read()
    if d[:8] != b"HELICAP1":
        raise SystemExit(f"{path}: not a capture")
    i, out = 16, []
    while i + 11 <= len(d):
        t, s, n = struct.unpack_from("<QBH", d, i)
        out.append((t, s, d[i + 11 : i + 11 + n]))
        i += 11 + n
    return out


def write_capture(path, records):
    with open(path, "wb") as f:
        f.write(b"HELICAP1" + struct.pack("<HHI", 1, 16, 0))
        for t, s, b in records:
            f.write(struct.pack("<QBH", t, s, len(b)) + bytes(b))


def stream_events(cap):
    """What the streamer writes: (capture s, socket 0-2, bytes, is_garbage), in time order."""
    ev = [(t / 1e9, s, b, False) for t, s, b in cap if s in (0, 1, 2) and t / 1e9 < STREAM_END]
    ev.append((GPS_GARBAGE_AT, 1, GPS_GARBAGE, True))
    ev.sort(key=lambda e: e[0])
    return ev


def parse_frames(chunks):
    """chunks: [(t, bytes)] in order -> (frames [(t_of_last_byte, frame)], crc_fail, dropped)."""
    buf = bytearray()
    times = []  # per byte time
    for t, b in chunks:
        buf += b
        times += [t] * len(b)
    frames, crc_fail, dropped, i = [], 0, 0, 0
    n = len(buf)
    while i + FRAME_LEN <= n:
        if buf[i] == 0xA5 and buf[i + 1] == 0x5A and buf[i + 2] == 1:
            f = bytes(buf[i : i + FRAME_LEN])
            if struct.unpack_from("<H", f, 114)[0] == crc(f[:114]) and (f[4] & 3) != 3:
                frames.append((times[i + FRAME_LEN - 1], f))
                i += FRAME_LEN
                continue
            crc_fail += 1
        dropped += 1
        i += 1
    return frames, crc_fail, dropped


class Frame:
    def __init__(self, t, f):
        self.t, self.b = t, f
        self.seq, self.status, self.fresh = f[3], f[4], f[5]
        self.mode = f[4] & 3
        self.imu = f[6:37]
        self.mcu_us = struct.unpack_from("<I", f, 37)[0]
        self.m = self.mcu_us / 1e6
        self.mag_counts = f[41:47]
        self.mag_off = struct.unpack_from("<i", f, 47)[0]
        self.itow = struct.unpack_from("<I", f, 90)[0]
        self.gps_off = struct.unpack_from("<i", f, 94)[0]
        self.mux_id, self.mux_val = f[111], struct.unpack_from("<H", f, 112)[0]


def pct(xs, p):
    if not xs:
        return float("nan")
    s = sorted(xs)
    return s[min(len(s) - 1, int(round(p / 100 * (len(s) - 1))))]


def dist(xs, unit="ms", fmt=".2f"):
    if not xs:
        return "none"
    return (f"p50 {pct(xs,50):{fmt}} / p99 {pct(xs,99):{fmt}} / p99.9 {pct(xs,99.9):{fmt}} / "
            f"max {max(xs):{fmt}} {unit} (n={len(xs)})")


def quiet(cmd):
    """Runs cmd; its output is shown only if it fails."""
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        print(r.stdout[-3000:], r.stderr[-3000:], sep="\n")
        raise SystemExit(f"{' '.join(cmd)}: exit status {r.returncode}")


# ---- scheduling ------------------------------------------------------------------------------
def fifo(prio):
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))


def normal():
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def rt_available():
    try:
        fifo(1)
        normal()
        return True
    except (PermissionError, OSError):
        return False


# ---- the streamer (a child process: one thread, no GIL contention, its own priority) ------------
def streamer_main(args):
    """Connects to QEMU's three sensor ports, prints T0, writes every event at T0 + s, then writes
    `source scheduled written` per event (monotonic clock, shared with the runner) to args.log
    (source + 100 for the garbage)."""
    events = [(t, s, b, s + 100 * g) for t, s, b, g in stream_events(read_capture(args.capture))]
    stream(args, events, settle_s=0.2)


def stream(args, events, settle_s):
    """The streamer's loop, for this runner and tests/qemu/stall.py: SCHED_FIFO at args.prio when
    allowed, connects to QEMU's sensor ports (args.stream, comma-separated), prints `T0 <time>`,
    writes each event (capture s, socket 0-2, bytes, log code) at T0 + its time, logs `code
    scheduled written` per event to args.log, and closes the sockets `settle_s` later."""
    if args.prio:
        try:
            fifo(args.prio)
        except OSError as e:
            print(f"streamer: SCHED_FIFO refused ({e})", file=sys.stderr, flush=True)
    socks = []
    for p in [int(x) for x in args.stream.split(",")]:
        for _ in range(200):
            try:
                s = socket.create_connection(("127.0.0.1", p))
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                socks.append(s)
                break
            except OSError:
                time.sleep(0.05)
        else:
            raise SystemExit(f"streamer: cannot connect to QEMU's port {p}")
    time.sleep(0.3)
    t0 = time.monotonic() + 0.05
    print(f"T0 {t0!r}", flush=True)
    out = []
    mono, sleep = time.monotonic, time.sleep
    for ts, s, b, _ in events:
        target = t0 + ts
        d = target - mono()
        if d > 0:
            sleep(d)
        w = mono()
        socks[s].sendall(b)
        out.append((target, w))
    with open(args.log, "w") as f:
        for (target, w), (_, _, _, code) in zip(out, events):
            f.write(f"{code} {target!r} {w!r}\n")
    time.sleep(settle_s)
    for s in socks:
        s.close()


# ---- main ------------------------------------------------------------------------------------
def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--work", default="/tmp/qemu-e2e", help="scratch directory (emptied first)")
    ap.add_argument("--no-build", action="store_true", help="use the images and binaries as built")
    ap.add_argument("--no-rt", action="store_true", help="do not use SCHED_FIFO even if allowed")
    ap.add_argument("--icount", default=None,
                    help="QEMU -icount option, for evaluation only (e.g. shift=6,align=on,sleep=on: "
                         "worse timestamps, see docs/firmware.md)")
    ap.add_argument("--analyse", action="store_true",
                    help="analyse the run recorded in --work again (run.pickle), without running QEMU")
    ap.add_argument("--stream", help=argparse.SUPPRESS)
    ap.add_argument("--capture", help=argparse.SUPPRESS)
    ap.add_argument("--log", help=argparse.SUPPRESS)
    ap.add_argument("--prio", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.stream:
        streamer_main(args)
        return 0
    W = WORK[0] = args.work
    if args.analyse:
        with open(os.path.join(W, "run.pickle"), "rb") as f:
            v = pickle.load(f)
        # The run may have been saved elsewhere (a CI artefact): its paths are rebased onto --work.
        old = v["W"]
        for k, val in v.items():
            if isinstance(val, str) and (val == old or val.startswith(old + os.sep)):
                v[k] = W + val[len(old):]
        return analyse(v)
    os.makedirs(W, exist_ok=True)
    for f in os.listdir(W):
        p = os.path.join(W, f)
        if os.path.isfile(p):
            os.unlink(p)
        elif os.path.isdir(p):
            shutil.rmtree(p)

    # ---- build ---------------------------------------------------------------------------------
    if not args.no_build:
        log("building the emulator image (build-image.sh), heli-sim and nav-daemon (cargo --locked)")
        subprocess.run(["bash", "build-image.sh"], cwd=BOARD, check=True, stdout=subprocess.DEVNULL)
        subprocess.run(["cargo", "build", "--release", "--locked", "-q", "-p", "heli-sim",
                        "-p", "nav-daemon"], cwd=ROOT, check=True)
        if not shutil.which("defmt-print"):
            log("installing defmt-print (cargo install --locked)")
            subprocess.run(["cargo", "install", "defmt-print", "--locked", "--version", "1.2.0"], check=True)
    shutil.copy(ELF, W)   # the image this run runs, for its defmt log (and --analyse later)
    for tool in ("qemu-system-arm", "defmt-print"):
        if not shutil.which(tool):
            raise SystemExit(f"{tool} not found (apt-get install qemu-system-arm; "
                             f"cargo install defmt-print --locked --version 1.2.0)")
    sim = os.path.join(ROOT, "target", "release", "heli-sim")
    daemon = os.path.join(ROOT, "target", "release", "nav-daemon")
    simdir = os.path.join(W, "sim")
    quiet([sim, "fly", "--scenario", "hover", "--duration", "44", "--out", simdir])
    cap_path = os.path.join(simdir, "pins.cap")
    cap = read_capture(cap_path)
    events = stream_events(cap)
    imu_t = {b: t for t, s, b in cap if s == 0}
    log(f"capture: {len(events)} UART records (IMU {sum(1 for e in events if e[1]==0)}, "
        f"GPS {sum(1 for e in events if e[1]==1 and not e[3])}, mag {sum(1 for e in events if e[1]==2)})")

    # The host replay of the same capture as QEMU sees it: the same UART records (and the same GPS
    # garbage), no barometer (QEMU has no SPI2 device: all-zero words, absent), no pilot PWM (no input
    # capture), gear switches closed (QEMU's GPIO reads 0 = closed).
    qcap = [(0, 5, b"\x0f")] + [(int(round(ts * 1e9)), s, b) for ts, s, b, _ in events]
    qcap_path = os.path.join(W, "pins-qemu-view.cap")
    write_capture(qcap_path, qcap)
    repdir = os.path.join(W, "replay")
    quiet([sim, "replay", qcap_path, "--out", repdir])

    # ---- scheduling ----------------------------------------------------------------------------
    load0 = open("/proc/loadavg").read().split()[0]
    rt = not args.no_rt and rt_available()
    log("scheduling: " + (f"SCHED_FIFO (streamer {PRIO['streamer']}, daemon {PRIO['daemon']}, QEMU "
                          f"{PRIO['qemu']}, runner {PRIO['runner']})" if rt else
                          "normal (SCHED_FIFO not permitted or --no-rt): bounds still derived from the "
                          "measured jitter, expect more losses on a loaded host"))
    if rt:
        fifo(PRIO["runner"])  # threads and children inherit it; children raise their own

    # ---- QEMU ----------------------------------------------------------------------------------
    socks = [serial_socket() for _ in range(3)]
    ports = [x.getsockname()[1] for x in socks]
    qraw = os.path.join(W, "qemu.raw")
    qerr = open(os.path.join(W, "qemu.err"), "wb")
    cmd = ["qemu-system-arm", "-M", "netduinoplus2", "-nographic", "-monitor", "none",
           "-semihosting-config", "enable=on,target=native", "-kernel", ELF,
           "-chardev", "pty,id=link", "-serial", "chardev:link"]   # a -chardev: see serial_args
    if args.icount:
        cmd += ["-icount", args.icount]
    for x in socks:
        cmd += serial_args(x)
    # no thread of ours runs yet, so preexec_fn is safe here; all QEMU threads inherit the policy
    qemu = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=qerr,
                            pass_fds=[x.fileno() for x in socks],
                            preexec_fn=(lambda: fifo(PRIO["qemu"])) if rt else None)
    for x in socks:
        x.close()   # QEMU's now
    t_qemu = time.monotonic()
    procs.append(qemu)
    line = b""
    while not line.endswith(b"\n"):
        c = qemu.stdout.read(1)
        if not c:
            raise SystemExit("QEMU exited before printing its pty")
        line += c
    m = re.search(rb"(/dev/pts/\d+)", line)
    if not m:
        raise SystemExit(f"no pty in QEMU's first line: {line!r}")
    pty = m.group(1).decode()
    log(f"QEMU pid {qemu.pid}, link on {pty}, sensors on 127.0.0.1:{ports}")

    def pump():
        with open(qraw, "wb") as out:
            while True:
                d = qemu.stdout.read1(4096)
                if not d:
                    return
                out.write(d)
                out.flush()

    threading.Thread(target=pump, daemon=True).start()

    # ---- daemon A ------------------------------------------------------------------------------
    def start_daemon(tag, duration):
        rec, est = os.path.join(W, f"rec-{tag}.cap"), os.path.join(W, f"est-{tag}.csv")
        err = open(os.path.join(W, f"daemon-{tag}.err"), "w")
        c = [daemon, "run", "--port", pty, "--baud", "230400", "--record", rec, "--estimate", est,
             "--duration-s", f"{duration:.3f}"]
        if rt:
            c += ["--realtime", str(PRIO["daemon"]), "--mlock"]
        p = subprocess.Popen(c, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        procs.append(p)
        lines = []

        def rd():
            for ln in p.stderr:
                lines.append((time.monotonic(), ln.rstrip()))
                err.write(ln)
                err.flush()

        threading.Thread(target=rd, daemon=True).start()
        return p, rec, est, lines

    dA, recA, estA, linesA = start_daemon("A", 120)
    log(f"daemon A pid {dA.pid}")
    time.sleep(0.3)
    names = {os.SCHED_OTHER: "other", os.SCHED_FIFO: "fifo"}

    def policy(pid):
        try:
            return f"{names.get(os.sched_getscheduler(pid), '?')}/{os.sched_getparam(pid).sched_priority}"
        except OSError:
            return "?"

    sched = (f"daemon {policy(dA.pid)}, QEMU threads "
             + ",".join(policy(int(t)) for t in sorted(os.listdir(f"/proc/{qemu.pid}/task"))))

    # ---- streamer ------------------------------------------------------------------------------
    slog = os.path.join(W, "streamer.log")
    st = subprocess.Popen([sys.executable, os.path.abspath(__file__), "--stream",
                           ",".join(map(str, ports)), "--capture", cap_path, "--log", slog,
                           "--prio", str(PRIO["streamer"] if rt else 0)],
                          stdout=subprocess.PIPE, text=True)
    procs.append(st)
    t0_line = st.stdout.readline()
    if not t0_line.startswith("T0 "):
        raise SystemExit(f"streamer did not start: {t0_line!r}")
    t0 = float(t0_line.split()[1])
    log(f"streaming (streamer pid {st.pid})")
    imu_idx = [k for k, e in enumerate(events) if e[1] == 0]
    imu_sched = [t0 + events[k][0] for k in imu_idx]

    def at(ts):
        d = t0 + ts - time.monotonic()
        if d > 0:
            time.sleep(d)

    # ---- garbage on the link -------------------------------------------------------------------
    at(LINK_GARBAGE_AT)
    fd = os.open(pty, os.O_WRONLY | os.O_NOCTTY | os.O_NONBLOCK)
    link_garbage_w = time.monotonic()
    os.write(fd, LINK_GARBAGE)
    os.close(fd)
    log(f"{len(LINK_GARBAGE)} garbage bytes written on the link")

    # ---- kill daemon A right after its recording was flushed, half-way between two frames, while
    # it commands autonomous mode (its autopilot may ask for failsafe itself) -----------------------
    class Tail:
        """Follows daemon A's recording as it is flushed: the modes of its last commands and the IMU
        message in the last frame it recorded."""

        def __init__(self, path):
            self.path, self.pos, self.link, self.modes = path, 16, bytearray(), []

        def update(self):
            with open(self.path, "rb") as f:
                f.seek(self.pos)
                d = f.read()
            i = 0
            while i + 11 <= len(d):
                _, src, n = struct.unpack_from("<QBH", d, i)
                if i + 11 + n > len(d):
                    break
                if src == 16:
                    self.link += d[i + 11 : i + 11 + n]
                    del self.link[:-400]
                elif src == 17 and n == CMD_LEN:
                    self.modes.append(d[i + 11 + CMD_MODE])
                i += 11 + n
            self.pos += i

        def last_imu(self):
            k = len(self.link)
            while True:
                k = self.link.rfind(b"\xa5\x5a\x01", 0, k)
                if k < 0:
                    return None
                f = bytes(self.link[k : k + FRAME_LEN])
                if len(f) == FRAME_LEN and struct.unpack_from("<H", f, 114)[0] == crc(f[:114]):
                    return f[6:37]

    tail = Tail(recA)
    at(KILL_AFTER - 1.0)
    tail.update()
    at(KILL_AFTER)
    # The best moment: the flushed recording ends with the answer to the latest frame (then it holds
    # the very last command) and that command is autonomous. After 7 flushes without one, settle for
    # an autonomous last command (the failsafe check then bounds the unrecorded tail by the kill time).
    why = "no flush seen"
    for attempt in range(10):
        n0, deadline = len(linesA), time.monotonic() + 3.0
        while not any("frames/s" in ln for _, ln in linesA[n0:]):  # the flush follows this line
            if time.monotonic() > deadline or dA.poll() is not None:
                raise SystemExit("daemon A printed no health line for 3 s (or exited)")
            time.sleep(0.0002)
        time.sleep(0.001)   # the daemon (higher priority) flushes microseconds after the line
        flushed = time.monotonic()
        tail.update()
        i = bisect.bisect_right(imu_sched, flushed) - 1
        prev_w, next_w = imu_sched[i], imu_sched[min(i + 1, len(imu_sched) - 1)]
        kill_at = max(flushed, prev_w + 0.006)
        modes = tail.modes[-3:]
        if len(modes) < 3 or any(m != 1 for m in modes):
            why = f"last commands {modes} not all autonomous"
        elif kill_at >= next_w - 0.003:
            why = "flush too close to the next frame"
        elif attempt < 7 and tail.last_imu() != events[imu_idx[i]][2]:
            why = "the recording does not end with the latest frame (partial read or delayed frame)"
        else:
            why = ""
            break
        log(f"kill timing: flush {attempt + 1} skipped: {why}")
    if why:
        log(f"kill timing: no suitable flush in {attempt + 1}; killing now")
        kill_at = time.monotonic()
    rfd = os.open(pty, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)   # keeps the pty connected
    while time.monotonic() < kill_at:
        pass
    t_kill = time.monotonic()
    os.kill(dA.pid, signal.SIGKILL)
    dA.wait()
    log(f"daemon A killed (pid {dA.pid}) {1e3*(t_kill-flushed):.2f} ms after its flush, "
        f"{1e3*(t_kill-prev_w):.2f} ms after the last IMU write (flush {attempt + 1})")
    down = []
    while time.monotonic() < t_kill + RESTART_AFTER_KILL:
        try:
            d = os.read(rfd, 4096)
            if d:
                down.append((time.monotonic(), d))
        except BlockingIOError:
            time.sleep(0.001)
    dB, recB, estB, linesB = start_daemon("B", STREAM_END - (time.monotonic() - t0) - 0.5)
    t_restart = time.monotonic()
    log(f"daemon B pid {dB.pid}")
    time.sleep(0.5)
    os.close(rfd)
    st.wait(timeout=60)
    dB.wait(timeout=30)
    time.sleep(1.2)
    # let QEMU log one more health line, then stop it
    with open(f"/proc/{qemu.pid}/stat") as f:
        st_f = f.read().rsplit(")", 1)[1].split()
    qemu_cpu = (int(st_f[11]) + int(st_f[12])) / os.sysconf("SC_CLK_TCK")
    qemu_threads = []
    for tid in sorted(os.listdir(f"/proc/{qemu.pid}/task")):
        with open(f"/proc/{qemu.pid}/task/{tid}/stat") as f:
            x = f.read().rsplit(")", 1)[1].split()
        qemu_threads.append(f"{(int(x[11]) + int(x[12])) / os.sysconf('SC_CLK_TCK'):.1f}")
    qemu_wall = time.monotonic() - t_qemu
    qemu.send_signal(signal.SIGTERM)
    qemu.wait(timeout=10)
    time.sleep(0.2)
    if rt:
        normal()
    log("QEMU stopped; analysing")
    v = {k: val for k, val in locals().items() if k in ANALYSED}
    with open(os.path.join(W, "run.pickle"), "wb") as f:   # for --analyse
        pickle.dump(v, f)
    return analyse(v)


# What analyse() reads of a run (saved as run.pickle for --analyse).
ANALYSED = ("W", "simdir", "repdir", "events", "imu_t", "t0", "t_kill", "t_restart", "link_garbage_w",
            "recA", "recB", "estA", "linesA", "linesB", "down", "rt", "qraw", "slog", "sched", "load0",
            "qemu_cpu", "qemu_wall", "qemu_threads")


def analyse(v):
    W, simdir, repdir, events, imu_t = v["W"], v["simdir"], v["repdir"], v["events"], v["imu_t"]
    t0, t_kill, t_restart, link_garbage_w = v["t0"], v["t_kill"], v["t_restart"], v["link_garbage_w"]
    recA, recB, estA, linesA, linesB, down = v["recA"], v["recB"], v["estA"], v["linesA"], v["linesB"], v["down"]
    rt = v["rt"]
    elf = os.path.join(W, os.path.basename(ELF))   # the image this run ran (copied at its start)
    dlog = subprocess.run(["defmt-print", "-e", elf if os.path.exists(elf) else ELF],
                          stdin=open(v["qraw"], "rb"), capture_output=True, text=True).stdout
    open(os.path.join(W, "defmt.log"), "w").write(dlog)

    # streamer log -> writes[s] = [(scheduled, written, bytes)], same order as events
    writes = {0: [], 1: [], 2: []}
    gps_garbage_w = None
    with open(v["slog"]) as f:
        for ln, (ts, s, b, g) in zip(f, events):
            code, target, w = ln.split()
            if g:
                gps_garbage_w = float(w)
            else:
                writes[s].append((float(target), float(w), b))

    def rec_frames(path):
        r = read_capture(path)
        fr, cf, dr = parse_frames([(t / 1e9, b) for t, s, b in r if s == 16])
        cmds = [(t / 1e9, b) for t, s, b in r if s == 17]
        return [Frame(t, f) for t, f in fr], cf, dr, cmds

    fa, cfa, dra, cmda = rec_frames(recA)
    fb, cfb, drb, cmdb = rec_frames(recB)
    fdown, cfd, _ = parse_frames(down)
    fdown = [Frame(t, f) for t, f in fdown]

    rt_err = [ln for _, ln in linesA if "--realtime" in ln or "--mlock" in ln]
    check("host", None, f"scheduling {v['sched']}{' (' + '; '.join(rt_err) + ')' if rt_err else ''}; "
          f"{os.cpu_count()} CPUs, load average {v['load0']} at the start, "
          f"{open('/proc/loadavg').read().split()[0]} at the end; QEMU used {v['qemu_cpu']:.1f} s of CPU "
          f"in {v['qemu_wall']:.1f} s (threads: {' + '.join(v['qemu_threads'])} s)")

    # ---- host scheduling: the streamer's lateness (an RT thread at QEMU's priority waking at a
    # deadline: the probe of the host's scheduling jitter) -----------------------------------------
    imu_w = {b: w for _, w, b in writes[0]}
    late = [1e3 * (w - s) for s, w, _ in writes[0] + writes[1] + writes[2]]
    L9975 = pct(late, 99.75)
    p_stall = sum(1 for x in late if x > UART_GAP_MIN_MS) / len(late)
    check("host scheduling probe: streamer wake-up lateness (write - t0 - t_ns)", None,
          dist(late, fmt=".3f") + f", p99.75 {L9975:.3f} ms, P(> {UART_GAP_MIN_MS} ms) = {100*p_stall:.3f} % "
          + (f"(SCHED_FIFO {PRIO['streamer']}, QEMU's priority)" if rt else "(normal priority)"))

    # clocks: MCU us clock - runner clock (+ the fastest IMU delivery); daemon clock - MCU clock
    offM = min(f.m - imu_w[f.imu] for f in fa + fb + fdown if f.imu in imu_w)
    cA = min(f.t - f.m for f in fa)          # + the fastest MCU -> daemon transit
    fwd = [1e3 * (f.t - f.m - cA) for f in fa]
    check("link MCU -> daemon transit (frame's IMU time -> daemon read, minus the fastest)", None, dist(fwd))
    if fdown:
        tdown = [1e3 * (f.t - (f.m - offM)) for f in fdown]
        check("link MCU -> runner transit after the kill (absolute, pty)", None, dist(tdown))

    # ---- frames --------------------------------------------------------------------------------
    win = [f for f in fa if f.imu in imu_w and WINDOW[0] <= imu_w[f.imu] - t0 < WINDOW[1]]
    span = win[-1].m - win[0].m if len(win) > 1 else 0
    rate = (len(win) - 1) / span if span else 0
    wr = [w for s, w, _ in writes[0] if WINDOW[0] <= s - t0 < WINDOW[1]]
    n_imu = len(wr)
    in_rate = (n_imu - 1) / (wr[-1] - wr[0])
    lost = n_imu - len(win)
    # every lost IMU message must be one the MCU counted (truncated by a QEMU delivery stall, or a
    # checksum error); the window is bracketed by the 1 Hz defmt counters
    bl = [(float(t), int(tr)) for t, tr in
          re.findall(r"^(\d+\.\d+) INFO\s+bytes imu=\d+ \(msgs \d+ dropped \d+ truncated (\d+)\)", dlog, re.M)]
    hl_ck = [(float(t), int(c) + int(ms)) for t, c, ms in
             re.findall(r"^(\d+\.\d+) INFO\s+health \d+: .*? imu cksum=(\d+) missed=(\d+)", dlog, re.M)]
    wm0, wm1 = win[0].m, win[-1].m
    b0 = [x for x in bl if x[0] < wm0 - 0.02]
    b1 = [x for x in bl if x[0] > wm1 + 0.02]
    c0 = [x for x in hl_ck if x[0] < wm0 - 0.02]
    c1 = [x for x in hl_ck if x[0] > wm1 + 0.02]
    counted = (b1[0][1] - b0[-1][1]) + (c1[0][1] - c0[-1][1]) if b0 and b1 and c0 and c1 else None
    # loss budget: a message is cut when one of its 30 inter-byte deliveries stalls > 4 ms; the probe
    # gives the probability of such a stall for a thread at QEMU's priority (union bound, + 3)
    budget = 3 + 30 * n_imu * p_stall
    expect = in_rate * len(win) / n_imu
    ok = abs(rate - expect) < 0.3 and counted is not None and lost <= counted and lost <= budget
    check("frame rate over the window", ok,
          f"{len(win)} frames in {span:.3f} s (MCU clock) = {rate:.3f} Hz for {n_imu} IMU messages written "
          f"at {in_rate:.3f} Hz (host clock): {lost} lost, {counted} counted by the MCU (truncated + checksum "
          f"errors + missed, defmt {b0[-1][0] if b0 else '?'}..{b1[0][0] if b1 else '?'} s); asserted: rate = input rate "
          f"x delivered fraction ({expect:.3f} Hz) within 0.3 Hz, lost <= counted, lost <= 3 + 30 x "
          f"{n_imu} x P(stall) = {budget:.1f}")
    deliv = [1e3 * (f.m - imu_w[f.imu] - offM) for f in win]
    check("IMU delivery (write -> MCU first-byte time, minus the fastest)", None, dist(deliv))
    crc_d = []
    for lines in (linesA, linesB):
        h = [re.search(r"CRC errors (\d+)", ln) for _, ln in lines]
        h = [int(x.group(1)) for x in h if x]
        crc_d.append(max(h) if h else -1)
    check("CRC errors", cfa == 0 and cfb == 0 and cfd == 0 and crc_d[0] == 0 and crc_d[1] == 0,
          f"recordings: {cfa} (A) {cfb} (B) {cfd} (runner, daemon down) CRC-failed candidates; daemon's own "
          f"count A {crc_d[0]} B {crc_d[1]}; {len(fa)}+{len(fdown)}+{len(fb)} frames")

    def gaps(frames):
        return sum(1 for a, b in zip(frames, frames[1:]) if (b.seq - a.seq) & 0xFF != 1)

    check("sequence counter without gaps", gaps(fa) == 0 and gaps(fb) == 0 and gaps(fdown) == 0,
          f"non-+1 steps: A {gaps(fa)} over {len(fa)} frames, runner while no daemon {gaps(fdown)} over "
          f"{len(fdown)}, B {gaps(fb)} over {len(fb)}")

    # ---- relative timestamps -------------------------------------------------------------------
    corr = {s: (CHAR_US[s] - CHAR_US[0]) / 1e3 if BOARD_SUBTRACTS_CHAR_TIME else 0.0 for s in (1, 2)}
    mag_by = {}
    for s, w, b in writes[2]:
        mag_by.setdefault(b[:6], []).append(w)
    gps_by = {struct.unpack_from("<I", b, 6)[0]: w for s, w, b in writes[1]}
    emag, egps = [], []
    for f in win:
        wi = imu_w[f.imu]
        if f.fresh & 1:
            c = struct.unpack("<3h", f.mag_counts)
            cands = mag_by.get(struct.pack(">3h", *c), [])
            if cands:
                wm = min(cands, key=lambda w: abs(w - wi - f.mag_off / 1e6))
                emag.append(f.mag_off / 1e3 - 1e3 * (wm - wi) + corr[2])
        if f.fresh & 4 and f.itow in gps_by:
            egps.append(f.gps_off / 1e3 - 1e3 * (gps_by[f.itow] - wi) + corr[1])
    # error = the sample's extra delivery delay - the IMU message's; each delivery is one wake-up of
    # QEMU's I/O thread and one of its vCPU. Union bound: p99 |error| <= 2 x p99.5(delivery) <=
    # 4 x p99.75(probe), plus QEMU's own delivery time on a quiet host (B0)
    B0 = 0.5
    b99 = B0 + 4 * L9975
    for name, e, nmin in (("magnetometer", emag, 1000), ("GPS", egps, 50)):
        a = [abs(x) for x in e]
        ok = len(a) > nmin and abs(pct(e, 50)) <= 0.2 and pct(a, 99) <= b99
        check(f"{name} offset vs injection times", ok,
              f"signed p50 {pct(e,50):+.3f} ms; |error| {dist(a, fmt='.3f')} over fresh samples; asserted "
              f"|p50| <= 0.2 ms and p99 <= {B0} + 4 x probe p99.75 {L9975:.3f} = {b99:.3f} ms")

    # ---- estimate vs truth, against the host replay of the same capture ------------------------
    truth = list(csv.DictReader(open(os.path.join(simdir, "truth.csv"))))
    tt = [float(r["t_true_s"]) for r in truth]

    def truth_at(t):
        i = bisect.bisect_left(tt, t)
        i = min(range(max(0, i - 1), min(len(tt), i + 1)), key=lambda k: abs(tt[k] - t))
        return truth[i]

    def errors(pairs):
        e = {"roll": [], "pitch": [], "yaw": [], "pos_h": [], "pos_v": []}
        for row, tr in pairs:
            e["roll"].append(float(row["roll_deg"]) - float(tr["roll_deg"]))
            e["pitch"].append(float(row["pitch_deg"]) - float(tr["pitch_deg"]))
            y = float(row["yaw_deg"]) - float(tr["yaw_deg"])
            e["yaw"].append((y + 180) % 360 - 180)
            e["pos_h"].append(math.hypot(float(row["x_m"]) - float(tr["x_m"]),
                                         float(row["y_m"]) - float(tr["y_m"])))
            e["pos_v"].append(float(row["z_m"]) - float(tr["z_m"]))
        return {k: math.sqrt(sum(x * x for x in v) / len(v)) if v else float("nan")
                for k, v in e.items()}

    def pair(est_csv, frames):  # one estimate row per decoded frame, in order: walk by seq
        out, j = [], 0
        for row in csv.DictReader(open(est_csv)):
            seq = int(row["seq"])
            while j < len(frames) and frames[j].seq != seq:
                j += 1
            if j >= len(frames):
                break
            f = frames[j]
            j += 1
            if f.imu in imu_t and EST_WINDOW[0] <= imu_t[f.imu] / 1e9 < EST_WINDOW[1]:
                out.append((row, truth_at(imu_t[f.imu] / 1e9)))
        return out

    pairs = pair(estA, fa)
    eq = errors(pairs)

    def replayed(rdir):
        frames = [Frame(t, f) for t, f in parse_frames(
            [(t / 1e9, b) for t, s, b in read_capture(os.path.join(rdir, "link.cap")) if s == 16])[0]]
        return frames, pair(os.path.join(rdir, "estimate.csv"), frames)

    rep_frames, rpairs_all = replayed(repdir)
    er_all = errors(rpairs_all)
    # The host replay of the messages QEMU delivered: the QEMU view without the IMU messages, NAV-SOLs
    # and magnetometer samples that reached no frame (cut by a delivery stall, or overwritten by a newer
    # sample before the next IMU message, which the replay's firmware core would overwrite as well).
    # A run that lost 16 % of its NAV-SOLs is then compared with a replay that lost the same ones: the
    # margin is left to the delivery jitter, not to which fixes a stall happened to cut.
    allf = sorted(fa + fdown + fb, key=lambda f: f.m)
    in_frames = {f.imu for f in allf}
    fixes = {f.itow for f in allf if f.fresh & 4}
    mag_seen = set()
    for f in allf:
        if f.fresh & 1:
            key = struct.pack(">3h", *struct.unpack("<3h", f.mag_counts))
            arrival = f.m + f.mag_off / 1e6 - offM
            cands = [w for w in mag_by.get(key, []) if abs(w - arrival) < 0.5]
            if cands:
                mag_seen.add(min(cands, key=lambda w: abs(w - arrival)))
    wi = {0: iter(writes[0]), 1: iter(writes[1]), 2: iter(writes[2])}
    dcap = [(0, 5, b"\x0f")]
    for ts, s, b, g in events:
        w = None if g else next(wi[s])[1]
        if g or (s == 0 and b in in_frames) or (s == 1 and struct.unpack_from("<I", b, 6)[0] in fixes) \
                or (s == 2 and w in mag_seen):
            dcap.append((int(round(ts * 1e9)), s, b))
    dcap_path = os.path.join(W, "pins-qemu-delivered.cap")
    write_capture(dcap_path, dcap)
    deldir = os.path.join(W, "replay-delivered")
    quiet([os.path.join(ROOT, "target", "release", "heli-sim"), "replay", dcap_path, "--out", deldir])
    _, rpairs = replayed(deldir)
    er = errors(rpairs)
    in_est = [(int(round(ts * 1e9)), s, b) for ts, s, b, g in events
              if not g and EST_WINDOW[0] <= ts < EST_WINDOW[1]]
    kept = set(dcap)
    n_dropped = {s: sum(1 for r in in_est if r[1] == s and r not in kept) for s in (0, 1, 2)}
    rows_sim = list(csv.DictReader(open(os.path.join(simdir, "estimate.csv"))))
    first_imu = min(imu_t.values()) / 1e9
    es = errors([(r, truth_at(float(r["t_s"]) + first_imu)) for r in rows_sim
                 if EST_WINDOW[0] <= float(r["t_s"]) + first_imu < EST_WINDOW[1]])
    n_exp = len(rpairs) - 5
    ok = all(eq[k] <= er[k] + EST_MARGIN[k] for k in EST_MARGIN) and len(pairs) >= n_exp
    check("estimate follows truth like the host replay of the messages QEMU delivered (RMS)", ok,
          ", ".join(f"{k} {eq[k]:.3f} (replay {er[k]:.3f}, +{EST_MARGIN[k]}; of every message {er_all[k]:.3f})"
                    for k in EST_MARGIN)
          + f" deg/m over {len(pairs)} frames ({len(rpairs)} in the replay; asserted >= {n_exp}), capture s "
          f"{EST_WINDOW[0]}-{EST_WINDOW[1]}, each recorded frame with its estimate row; in that window the "
          f"replay left out {n_dropped[0]} IMU messages, {n_dropped[1]} NAV-SOLs, {n_dropped[2]} magnetometer "
          f"samples that reached no frame")
    check("closed-loop simulation with every sensor, for scale", None,
          ", ".join(f"{k} {es[k]:.2f}" for k in EST_MARGIN) + " deg/m (with barometer, pilot PWM, real switches)")

    # ---- commands: the MCU applies the mode of the commands it receives ------------------------
    # cmds[j]: the command answering fa[j] (the daemon answers every frame it decodes, in order):
    # (lower bound of its arrival on the MCU clock = write time - cA, mode)
    def answers(frames, cmds, c):
        """{index of the frame answered: (lower bound of the command's arrival, mode)}: by the
        (seq, imu_mcu_time_us) the command echoes, which names one frame (the daemon answers only the
        newest frame of a backlog, so not every frame has an answer)"""
        by_key = {(f.seq, f.mcu_us): j for j, f in enumerate(frames)}
        out = {}
        for t, b in cmds:
            if len(b) != CMD_LEN:
                continue
            j = by_key.get((b[CMD_SEQ], struct.unpack_from("<I", b, CMD_TIME)[0]))
            if j is not None:
                out[j] = (t - c, b[CMD_MODE])
        return out

    cmd_of = answers(fa, cmda, cA)
    cB = min(f.t - f.m for f in fb) if fb else 0.0
    cmd_of_b = answers(fb, cmdb, cB)
    idx = {id(f): i for i, f in enumerate(fa)}
    # command delay bound, measured where the commanded mode changes (the daemon's own decisions, and
    # its first autonomous command after a start): the first frame showing the new mode was built
    # (within 4 ms of its IMU time) after the command arrived
    tb, lag = [], []
    for frames, co in ((fa, cmd_of), (fb, cmd_of_b)):
        for j, (a_lo, mode) in sorted(co.items()):
            pm = co.get(j - 1)
            if (pm and pm[1] != mode) or (pm is None and frames[j].mode != mode):
                k = next((k for k in range(j + 1, min(j + 5, len(frames))) if frames[k].mode == mode), None)
                if k is not None:
                    tb.append(1e3 * (frames[k].m - a_lo) + UART_GAP_MIN_MS)
                    lag.append(k - j)
    # ... and from the frames' own transit: the commands take the same pty and QEMU I/O thread back,
    # so their delay is bounded like the slowest frame's: its jitter + twice the fastest transit (the
    # runner's absolute reading after the kill) + 4 ms
    fwd_min = min(tdown) if fdown else 0.0
    t_sym = max(fwd) + 2 * fwd_min + UART_GAP_MIN_MS
    T_back = max(tb + [t_sym])
    check("command delay bound T_back (arrival - write time, MCU clock)", None,
          f"{T_back:.2f} ms = max of {len(tb)} commanded mode changes (first frame showing the new mode + 4 ms: "
          f"{max(tb) if tb else float('nan'):.2f} ms; frames until applied {sorted(set(lag))}) and the frames' "
          f"transit (max jitter {max(fwd):.2f} + 2 x fastest {fwd_min:.2f} + 4 = {t_sym:.2f} ms)")
    # Frame k shows the mode of the last command the MCU accepted, if that one arrived within the last
    # 40 ms (+1 ms servo update), else failsafe. A command answering frame s is accepted if it is
    # validated within 40 ms of frame s's IMU time (f.m, the MCU clock) and frame s is still among the
    # last 16 frames sent; its arrival is in [a_lo, a_lo + T_back], its validation within 1 ms of it
    # (the main loop, woken by the command or by its 1 kHz tick). A frame is built after its
    # IMU message's first byte (f.m) and before the daemon read it less the fastest transit
    # (f.t - cA): usually within 4 ms of f.m, but after a vCPU stall a burst of frames goes out late,
    # built after commands that arrived meanwhile. So frame k's mode must be that of a command that
    # possibly arrived before it was built, possibly was accepted and possibly was still in force;
    # failsafe is allowed only if no command surely arrived, was surely accepted and was surely still
    # in force, whenever in that interval the frame was built.
    G, TB = UART_GAP_MIN_MS / 1e3, T_back / 1e3

    in_a = {id(f) for f in fa}

    def built_by(fr):
        """The latest MCU time frame fr can have been built at: its reading (daemon A's record, or the
        runner's after the kill, on the host clock) less the fastest transit."""
        return max(fr.m, fr.t - cA if id(fr) in in_a else fr.t + offM) + G
    def possibly_fresh(jj, a):
        """The command answering fa[jj], arriving from a (lower bound), may have been accepted."""
        return a <= fa[jj].m + CMD_MAX_AGE_S

    def surely_fresh(jj, a):
        """... was surely accepted: validated (by a + T_back + 1 ms) within 40 ms of fa[jj]'s IMU time,
        with fewer than 16 frames possibly built since (frames are built at or after their IMU time)."""
        late = a + TB + 0.001
        newer = sum(1 for fr in fa[jj + 1 : jj + 1 + SENT_FRAMES_KEPT] if fr.m <= late)
        return late <= fa[jj].m + CMD_MAX_AGE_S and newer < SENT_FRAMES_KEPT

    viol, one = [], 0
    for f in win:
        k = idx[id(f)]
        allowed, sure = set(), False
        # every command answering a frame of the last second (a burst after a delivery stall puts
        # a dozen frames into 45 ms: a fixed count of frames back is not enough)
        jj0 = k
        while jj0 > 0 and fa[jj0 - 1].m > f.m - 1.0:
            jj0 -= 1
        for jj in range(jj0, k):
            c = cmd_of.get(jj)
            if not c:
                continue
            a = c[0]
            if a < built_by(f) and possibly_fresh(jj, a) and a + TB + 0.041 > f.m:
                allowed.add(c[1])
            if a + TB < f.m and surely_fresh(jj, a) and a > built_by(f) - 0.040:
                sure = True
        if not sure:
            allowed.add(2)
        if f.mode not in allowed:
            viol.append((f.seq, f.mode, sorted(allowed)))
        if cmd_of.get(k - 1) and f.mode == cmd_of[k - 1][1]:
            one += 1
    modes_win = [f.mode for f in win]
    cm = [cmd_of[idx[id(f)]][1] for f in win if idx[id(f)] in cmd_of]
    rep_modes = [r["cmd_mode"] for r in csv.DictReader(open(os.path.join(repdir, "estimate.csv")))]
    rep_win = [m for f, m in zip(rep_frames, rep_modes)
               if f.imu in imu_t and WINDOW[0] <= imu_t[f.imu] / 1e9 < WINDOW[1]]
    check("the MCU flies the mode it is commanded, frame by frame", not viol and len(win) > 1000,
          f"{len(win)} frames: {modes_win.count(1)} autonomous, {modes_win.count(2)} failsafe (commands: "
          f"{cm.count(1)} autonomous, {cm.count(2)} failsafe, the daemon's own decisions; host replay: "
          f"{rep_win.count('autonomous')} / {rep_win.count('failsafe')}); mode = the answer to the previous "
          f"frame in {one}; asserted for every frame: its mode is that of a command possibly accepted and in "
          f"force (arrival within T_back of its write), failsafe only if none surely was: {len(viol)} "
          f"violations {viol[:5]}")
    # servo outputs (defmt health `mode=auto servos=[..]`) equal a command in force at that time
    hl = re.findall(r"^(\d+\.\d+) INFO\s+health \d+: .*?mode=(\w+) servos=\[([\d, ]+)\]", dlog, re.M)
    cmd_w = []  # (lower bound of arrival, widths) for daemons A and B
    for t, b in cmda:
        if len(b) == CMD_LEN:
            cmd_w.append((t - cA, tuple(struct.unpack_from("<5H", b, CMD_SERVO))))
    if fb:
        cmd_w += [(t - cB, tuple(struct.unpack_from("<5H", b, CMD_SERVO))) for t, b in cmdb if len(b) == CMD_LEN]
    auto_lines = [(float(t), tuple(int(x) for x in s.split(","))) for t, m, s in hl if m.startswith("auto")]
    match = sum(1 for tl, sv in auto_lines
                if any(w == sv and tl - 0.1 < a < tl for a, w in cmd_w))
    check("servo outputs follow the commands (defmt health)",
          len(auto_lines) >= 10 and match == len(auto_lines),
          f"{len(auto_lines)} of {len(hl)} health lines autonomous; servo widths equal to a command received in "
          f"the 100 ms before the line in {match}; e.g. {auto_lines[len(auto_lines)//2] if auto_lines else None}; "
          f"asserted all")

    # ---- failsafe after the kill (MCU clock) ---------------------------------------------------
    j_last = max(cmd_of) if cmd_of else None
    last = cmd_of[j_last] if cmd_of else None
    complete = bool(fdown and j_last == len(fa) - 1 and (fdown[0].seq - fa[-1].seq) & 0xFF == 1)
    if last and fdown:
        # The last recorded command cannot have arrived before it was written (a_lo). Its delay is
        # bounded by the mode-change bound and by the frames' transit within 0.5 s of the kill (a host
        # stall that delays the last command delays the frames around it as well). If the recording
        # lost frames the daemon read and answered just before the kill, the last command was written
        # before the kill: the latest arrival is then the kill + that bound.
        tk = t_kill + offM
        near = [x for f, x in zip(fa, fwd) if tk - 0.5 < f.m <= tk]
        near += [x - fwd_min for f, x in zip(fdown, tdown) if f.m < tk + 0.5]
        T_kill = max(tb + [max(near) + 2 * fwd_min + UART_GAP_MIN_MS]) if near else T_back
        a_lo = last[0]
        a_hi = a_lo + T_kill / 1e3 if complete else tk + T_kill / 1e3
        post = sorted([f for f in fa[-4:] + fdown if f.m > a_lo - 0.1], key=lambda f: f.m)
        first_fs = next((f for f in post if f.mode == 2 and f.m > a_lo), None)
        autos = [f for f in post if f.mode == 1 and (first_fs is None or f.m < first_fs.m)]
        if first_fs and autos:
            la, fs = autos[-1].m, first_fs.m
            # Frames between the two that no recording holds (read by daemon A, unrecorded at the kill)
            # have an unknown mode, so nothing is asserted of them: an upper bound on their time would
            # fail a correct MCU whenever the bound is loose (the slowest delivery of a noisy host
            # exceeds a frame period). The bounds hold on the recorded frames, and no recorded frame
            # may lie between the two.
            between = {(autos[-1].seq + k) & 0xFF for k in range(1, (first_fs.seq - autos[-1].seq) & 0xFF)}
            recorded = {f.seq for f in post if la < f.m < fs}
            unknown = sorted(between - recorded)
            consecutive = not (between & recorded)
            # the failsafe frame was built by built_by(first_fs): a burst after a stall goes out late
            fs_hi = built_by(first_fs)
            ok = (last[1] == 1 and 1e3 * (fs_hi - a_lo) >= 40.0 and 1e3 * (la - a_hi) <= 41.0
                  and consecutive)
            check("failsafe after the daemon is killed (emulated time)", ok,
                  f"recording {'complete' if complete else 'lost frames'} up to the kill (last frame seq "
                  f"{fa[-1].seq}, first unread {fdown[0].seq}); last command (mode {last[1]}) written at the kill "
                  f"{1e3*(a_lo - tk):+.1f} ms, arrived by {1e3*(a_hi - tk):+.1f} ms (delay bound {T_kill:.1f} ms); "
                  f"last autonomous frame {1e3*(la - a_lo):.1f} ms, first failsafe frame {1e3*(fs - a_lo):.1f} ms "
                  f"after the write (frames {1e3*(fs - la):.1f} ms apart; between them unrecorded {unknown}) -> "
                  f"pass-through between {1e3*(la - a_hi):.1f} and {1e3*(fs - a_lo):.1f} ms after the "
                  f"command arrived (MCU clock); asserted: last command autonomous, first failsafe built (by "
                  f"{1e3*(fs_hi - a_lo):.1f} ms) >= 40 ms after the write, last autonomous frame <= 41 ms after the latest arrival, no recorded frame "
                  f"between them (an unrecorded one's mode is unknown: not asserted)")
        else:
            check("failsafe after the daemon is killed (emulated time)", False,
                  f"no autonomous -> failsafe transition after the last command (last command mode {last[1]}, "
                  f"{len(post)} frames)")
    else:
        check("failsafe after the daemon is killed (emulated time)", False,
              f"{len(cmd_of)} commands recorded, {len(fdown)} frames read after the kill")

    # ---- resume after restart ------------------------------------------------------------------
    # The daemon needs a second of IMU data at most (filter initialisation, then the autopilot's
    # engage); QEMU's delivery stalls lose IMU messages (the MCU then sends heartbeat frames without
    # one), so the bound is on the frames with an IMU message before the first autonomous one, and
    # on the first frame being read promptly. The times are reported.
    auto_b = next((f for f in fb if f.mode == 1), None)
    if auto_b and fb:
        offB = min(f.t - imu_w[f.imu] for f in fb if f.imu in imu_w)
        t_first = fb[0].t - offB
        t_auto = auto_b.t - offB
        before = fb[:fb.index(auto_b)]
        n_imu = sum(1 for f in before if f.imu in imu_w)
        ok = n_imu <= 75 and t_first - t_restart <= 0.5
        check("autonomous again after the restart", ok,
              f"first frame read {1e3*(t_first-t_restart):.0f} ms after the restart, first autonomous frame "
              f"{1e3*(t_auto-t_restart):.0f} ms after it (host clock; {1e3*(auto_b.m - offM - t_restart):.0f} ms "
              f"on the MCU clock), after {len(before)} frames, {n_imu} with an IMU message; asserted: first "
              f"frame read <= 500 ms after the restart, <= 75 IMU frames (1 s) before the first autonomous")
    else:
        check("autonomous again after the restart", False, f"{len(fb)} frames, none autonomous")

    # ---- garbage -------------------------------------------------------------------------------


    # A NAV-SOL that a QEMU delivery stall cut is dropped whole (60 bytes), but its bytes are counted
    # as they trickle in: between its write (wm, on the MCU clock with the fastest delivery) and
    # wm + D, D the slowest IMU delivery seen plus the message's own 9600-baud length and a frame's
    # build time; the garbage likewise. A counter frame samples the counter when it is built, after
    # its IMU message arrived whole: between f.m and f.m + D. The counter window [d0, d1] is widened,
    # one counter frame at a time, until both edges are clear of the garbage (d0 surely sampled before
    # it arrived, d1 surely after) and of every missing NAV-SOL; it then holds the garbage and whole
    # cut messages only, and the count is exact.
    D = (max(deliv) + 1e3 * NAVSOL_LEN * CHAR_US[1] / 1e6 + UART_GAP_MIN_MS) / 1e3
    nav = [(w + offM, struct.unpack_from("<I", b, 6)[0]) for s, w, b in writes[1]]
    lost_nav = [wm for wm, it in nav if not any(f.fresh & 4 and f.itow == it for f in allf)]

    def mux_pair(mid, t_host, avoid=()):
        """The counter frames of mux slot `mid` nearest the write at t_host (host clock), within 2 s:
        the last one surely sampled before the write's bytes arrived and the first one surely sampled
        after (a frame samples its counter between f.m and f.m + D), neither within D of an event
        written at a time in `avoid` (MCU clock)."""
        tm = t_host + offM
        clear = lambda f: f.mux_id == mid and not any(wm - D < f.m < wm + D for wm in avoid)
        before = next((f for f in reversed(allf) if tm - 2 < f.m < tm - D and clear(f)), None)
        after = next((f for f in allf if tm + D < f.m < tm + D + 2 and clear(f)), None)
        return before, after

    d0, d1 = mux_pair(0x14, gps_garbage_w, avoid=lost_nav)
    k0, k1 = mux_pair(0x13, gps_garbage_w)
    if d0 and d1 and k0 and k1:
        cut = [wm for wm in lost_nav if d0.m < wm and wm + D < d1.m]
        dd = (d1.mux_val - d0.mux_val) % 65536
        dk = (k1.mux_val - k0.mux_val) % 65536
        ok = dd == len(GPS_GARBAGE) + NAVSOL_LEN * len(cut) and dk == 0
        check("garbage on the GPS port dropped and counted, nothing else lost", ok,
              f"GpsBytesDropped {d0.mux_val} -> {d1.mux_val} (+{dd}) over MCU {d0.m:.3f}..{d1.m:.3f} s "
              f"(garbage written at {gps_garbage_w + offM:.3f} s; D = {1e3*D:.1f} ms); {len(GPS_GARBAGE)} garbage "
              f"bytes written; NAV-SOLs missing from the frames in the window {len(cut)} (each one QEMU cut = "
              f"{NAVSOL_LEN} dropped bytes); GpsChecksumErrors +{dk}; asserted +{len(GPS_GARBAGE)} + "
              f"{NAVSOL_LEN} x {len(cut)}, checksum +0")
    else:
        check("garbage on the GPS port dropped and counted, nothing else lost", False,
              "no counter frames clear of cut NAV-SOLs within 2 s of the garbage")
    l0, l1 = mux_pair(0x1A, link_garbage_w)   # garbage is delayed like any delivery
    r0, r1 = mux_pair(0x19, link_garbage_w)
    if l0 and l1 and r0 and r1:
        dl = (l1.mux_val - l0.mux_val) % 65536
        dr = (r1.mux_val - r0.mux_val) % 65536
        # the recorded frames from the first to the last within 0.5 s of the window, contiguous in
        # recording order: a heartbeat frame (IMU silent) carries its send time, which may be later
        # than the next frame's IMU time, so a filter on f.m alone can cut one out of the middle
        inside = [k for k, f in enumerate(fa) if l0.m - 0.5 <= f.m <= l1.m + 0.5]
        around = fa[inside[0]:inside[-1] + 1] if inside else []
        # a command answering frame s is stale when it is validated more than 40 ms after frame s's
        # IMU time (or s left the MCU's record of 16 frames): surely if its earliest arrival is past
        # that, possibly if it may have been
        sure = maybe = n_c = 0
        for j, (a, mode) in cmd_of.items():
            if r0.m <= a <= r1.m:
                n_c += 1
                if not possibly_fresh(j, a):
                    sure += 1
                elif not surely_fresh(j, a):
                    maybe += 1
        ok = dl == len(LINK_GARBAGE) and sure <= dr <= sure + maybe and gaps(around) == 0
        check("garbage on the link dropped and counted, nothing else lost", ok,
              f"LinkBytesDropped {l0.mux_val} -> {l1.mux_val} (+{dl}, {len(LINK_GARBAGE)} written); "
              f"CommandsRejected +{dr} over MCU {r0.m:.3f}..{r1.m:.3f} s with {n_c} commands, {sure} surely and "
              f"{maybe} possibly stale; seq gaps {gaps(around)} in {len(around)} frames; asserted +{len(LINK_GARBAGE)} "
              f"exactly, rejected in [{sure}, {sure + maybe}], no gap")
    else:
        check("garbage on the link dropped and counted, nothing else lost", False, "no counter frames")

    last_h = [ln for ln in dlog.splitlines() if "health" in ln or " bytes imu" in ln][-2:]
    check("MCU counters at the end (defmt)", None, " || ".join(x.strip() for x in last_h))

    failed = [n for n, ok, _ in results if ok is False]
    print(f"\n{sum(1 for r in results if r[1])} passed, {len(failed)} failed, "
          f"{sum(1 for r in results if r[1] is None)} not asserted; total {time.monotonic()-T_START:.1f} s")
    if failed:
        print("FAILED: " + ", ".join(failed))
        print("---- tail of the defmt log ----")
        print("\n".join(dlog.splitlines()[-25:]))
        print("---- tail of QEMU stderr ----")
        print(open(os.path.join(W, "qemu.err")).read()[-2000:])
        return 1
    return 0


def cleanup():
    for p in procs:
        if p.poll() is None:
            try:
                os.kill(p.pid, signal.SIGKILL)
                p.wait(timeout=5)
            except Exception:
                pass


T_START = time.monotonic()
if __name__ == "__main__":
    rc = 2
    try:
        rc = main()
    except BaseException as e:
        import traceback
        traceback.print_exc()
        raw = os.path.join(WORK[0], "qemu.raw")
        if os.path.exists(raw):
            out = subprocess.run(["defmt-print", "-e", ELF], stdin=open(raw, "rb"),
                                 capture_output=True, text=True).stdout
            print("---- tail of the defmt log ----\n" + "\n".join(out.splitlines()[-25:]))
        rc = 2
    finally:
        cleanup()
    sys.exit(rc)
