#!/usr/bin/env python3
"""QEMU stall check (issue 12): the real emulator image under QEMU (netduinoplus2), fed the
simulator's sensor streams over loopback TCP, the real `nav-daemon run` on a pty, and the daemon
SIGSTOPped for 2, 4, 8 and 30 s. Asserts that no command was applied more than 40 ms after its frame
(on the MCU's clock), that the stale answers after each SIGCONT were refused (CommandsRejected grew
by them) and that fresh ones were applied again (the frames' mode returns to autonomous).

    python3 tests/qemu/stall.py            # exit status 0 = every asserted check passed
    python3 tests/qemu/stall.py --no-30    # 2, 4 and 8 s only (35 s less)

The runner is the wire. QEMU's USART writes each byte with a blocking call: on a pty whose buffer
is full (the daemon stopped, ~2 s of frames) the whole emulated MCU would freeze, which a real UART
never does. So QEMU's link USART is a TCP chardev that the runner reads continuously; it writes the
bytes to the daemon's pty non-blocking and drops (and counts) what the pty cannot take, as a
receiver overrun drops them, and relays the daemon's commands back to QEMU. It sees every sensor
frame and every command, with host times, which is what the assertions use.

Around each SIGCONT the wire is also quiet for a while (QUIET_BEFORE before it to QUIET_AFTER
after it: QEMU's frames dropped, as in nav-daemon/tests/pty_stall.rs's last stall), so that the
newest frame the daemon holds when it resumes is old and its answer is surely stale: the daemon
answers only the newest frame of a backlog, and without the quiet that frame may be fresh (a 2 s
stall fits in the pty). `--quiet-after 0 --quiet-before 0` runs the plain stalls: stale answers are
then the ones the daemon sends while it drains the backlog (measured: one every ~35 frames of it
after 4 and 8 s, none after 2 s), and none is required.

Builds like tests/qemu/run.py (whose capture, frame and scheduling helpers it imports).
See docs/firmware.md, "The emulated stall check".
"""
import argparse
import os
import pickle
import select
import shutil
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
import tty

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import run as e2e  # noqa: E402  (tests/qemu/run.py: helpers only, its main() is not run)
from run import (CMD_LEN, CMD_MODE, CMD_SEQ, CMD_TIME, Frame, crc, dist, fifo,  # noqa: E402
                 normal, parse_frames, quiet, read_capture, rt_available, serial_args, serial_socket)

ROOT, BOARD, ELF = e2e.ROOT, e2e.BOARD, e2e.ELF
MAX_AGE_S = 0.040             # the MCU's command_max_age_us (docs/protocol.md, "Freshness")
FIRST_STOP = 10.0             # capture s: after the start-up sequencer (4.8 s) and the engage
AFTER = 5.0                   # s from a SIGCONT to the next SIGSTOP (or the end)
QUIET_BEFORE, QUIET_AFTER = 0.25, 0.5
RESUME_WITHIN = 3.0           # s after the quiet's end: autonomous again (the daemon re-initialises)
PRIO = {"daemon": 30, "wire": 25, "qemu": 20, "streamer": 20, "runner": 10}
MUX_REJECTED = 0x19
# Slack for a command's delivery into the MCU and its validation in the main loop, on top of the
# slowest IMU delivery measured in the run (the same chardev -> USART RX path); see analyse().
VALIDATE_SLACK_S = 0.002

procs = []
results = []


def log(msg):
    print(f"[{time.monotonic() - T_START:7.2f}] {msg}", flush=True)


def check(name, ok, figure):
    results.append((name, ok, figure))
    tag = {True: "PASS", False: "FAIL", None: "INFO (not asserted)"}[ok]
    print(f"{tag:20s} {name}: {figure}", flush=True)


def events_of(cap, end):
    """What the streamer writes: (capture s, socket 0-2, bytes), in time order (no garbage)."""
    return sorted([(t / 1e9, s, b) for t, s, b in cap if s in (0, 1, 2) and t / 1e9 < end],
                  key=lambda e: e[0])


def streamer_main(args):
    """run.py's streamer loop on this check's events: each record at T0 + its capture time, then
    `socket scheduled written` per record (monotonic clock)."""
    events = [(t, s, b, s) for t, s, b in events_of(read_capture(args.capture), args.end)]
    e2e.stream(args, events, settle_s=0.5)


class Wire:
    """QEMU's link USART (TCP) <-> the daemon's pty. Up: every chunk QEMU sends is recorded and
    written to the pty master non-blocking; what the pty does not take is dropped and counted (a
    receiver overrun), and everything is dropped inside a quiet window. Down: whatever the daemon
    writes is recorded and sent to QEMU."""

    def __init__(self, sock, master, prio):
        self.sock, self.master, self.prio = sock, master, prio
        self.up = []        # (host t, bytes, written to the pty, dropped in a quiet window)
        self.down = []      # (host t before the send to QEMU, host t after, bytes)
        self.quiet = []     # [(from, to)] monotonic
        self.stop = False
        os.set_blocking(master, False)

    def _rt(self):
        if self.prio:
            try:
                fifo(self.prio)
            except OSError:
                pass

    def up_loop(self):
        self._rt()
        while True:
            try:
                d = self.sock.recv(65536)
            except OSError:
                return
            if not d:
                return
            t = time.monotonic()
            if any(a <= t < b for a, b in self.quiet):
                self.up.append((t, d, 0, True))
                continue
            n = 0
            try:
                n = os.write(self.master, d)
            except (BlockingIOError, OSError):
                pass
            self.up.append((t, d, n, False))

    def down_loop(self):
        self._rt()
        while not self.stop:
            r, _, _ = select.select([self.master], [], [], 0.1)
            if not r:
                continue
            try:
                d = os.read(self.master, 4096)
            except (BlockingIOError, OSError):
                continue
            if not d:
                continue
            t = time.monotonic()
            try:
                self.sock.sendall(d)
            except OSError:
                return
            self.down.append((t, time.monotonic(), d))


def parse_commands(down):
    """[(t_before, t_after, bytes)] -> [(t_before, t_after, seq, frame_time_us, mode)]: every
    well-formed command (sync C3 3C, version 2, CRC), with the times of the chunk that ended it."""
    buf, times, out, i = bytearray(), [], [], 0
    for ta, tb, d in down:
        buf += d
        times += [(ta, tb)] * len(d)
    while i + CMD_LEN <= len(buf):
        if buf[i] == 0xC3 and buf[i + 1] == 0x3C and buf[i + 2] == 2:
            c = bytes(buf[i:i + CMD_LEN])
            if struct.unpack_from("<H", c, CMD_LEN - 2)[0] == crc(c[:CMD_LEN - 2]):
                ta, tb = times[i + CMD_LEN - 1]
                out.append((ta, tb, c[CMD_SEQ], struct.unpack_from("<I", c, CMD_TIME)[0], c[CMD_MODE]))
                i += CMD_LEN
                continue
        i += 1
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--work", default="/tmp/qemu-stall", help="scratch directory (emptied first)")
    ap.add_argument("--no-build", action="store_true", help="use the images and binaries as built")
    ap.add_argument("--no-rt", action="store_true", help="do not use SCHED_FIFO even if allowed")
    ap.add_argument("--no-30", action="store_true", help="stall 2, 4 and 8 s only (not 30 s)")
    ap.add_argument("--stalls", help="comma-separated stall lengths, s (overrides the default)")
    ap.add_argument("--quiet-before", type=float, default=QUIET_BEFORE)
    ap.add_argument("--quiet-after", type=float, default=QUIET_AFTER)
    ap.add_argument("--record", action="store_true", help="the daemon records the link (daemon.cap)")
    ap.add_argument("--elf", default=ELF, help="the image to run (default: the emulator image)")
    ap.add_argument("--analyse", action="store_true", help="analyse the run in --work again (run.pickle)")
    ap.add_argument("--stream", help=argparse.SUPPRESS)
    ap.add_argument("--capture", help=argparse.SUPPRESS)
    ap.add_argument("--log", help=argparse.SUPPRESS)
    ap.add_argument("--end", type=float, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--prio", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.stream:
        streamer_main(args)
        return 0
    W = args.work
    if args.analyse:
        with open(os.path.join(W, "run.pickle"), "rb") as f:
            return analyse(W, pickle.load(f))
    os.makedirs(W, exist_ok=True)
    for f in os.listdir(W):
        p = os.path.join(W, f)
        if os.path.isfile(p):
            os.unlink(p)
        elif os.path.isdir(p):
            shutil.rmtree(p)
    stalls = ([float(x) for x in args.stalls.split(",")] if args.stalls
              else [2.0, 4.0, 8.0] + ([] if args.no_30 else [30.0]))
    # the schedule (capture s): stop, continue; the stream ends AFTER s after the last continue
    sched, t = [], FIRST_STOP
    for L in stalls:
        sched.append((t, t + L))
        t += L + AFTER
    stream_end = t
    log(f"stalls {stalls} s at {[round(a, 1) for a, _ in sched]} s; stream {stream_end:.1f} s; quiet "
        f"{args.quiet_before} s before to {args.quiet_after} s after each SIGCONT")

    if not args.no_build:
        log("building the emulator image (build-image.sh), heli-sim and nav-daemon (cargo --locked)")
        subprocess.run(["bash", "build-image.sh"], cwd=BOARD, check=True, stdout=subprocess.DEVNULL)
        subprocess.run(["cargo", "build", "--release", "--locked", "-q", "-p", "heli-sim",
                        "-p", "nav-daemon"], cwd=ROOT, check=True)
    elf = args.elf
    if not shutil.which("qemu-system-arm"):
        raise SystemExit("qemu-system-arm not found (apt-get install qemu-system-arm)")
    sim = os.path.join(ROOT, "target", "release", "heli-sim")
    daemon = os.path.join(ROOT, "target", "release", "nav-daemon")
    simdir = os.path.join(W, "sim")
    quiet([sim, "fly", "--scenario", "hover", "--duration", f"{stream_end + 1:.0f}", "--out", simdir])
    cap_path = os.path.join(simdir, "pins.cap")
    events = events_of(read_capture(cap_path), stream_end)
    log(f"capture: {len(events)} UART records (IMU {sum(1 for e in events if e[1] == 0)})")

    rt = not args.no_rt and rt_available()
    log("scheduling: " + ("SCHED_FIFO " + str(PRIO) if rt else "normal (SCHED_FIFO not permitted or --no-rt)"))
    if rt:
        fifo(PRIO["runner"])

    # ---- QEMU: the link (USART1) and the three sensor ports on loopback TCP ----------------------
    link_sock = serial_socket()
    socks = [serial_socket() for _ in range(3)]
    link_port, ports = link_sock.getsockname()[1], [x.getsockname()[1] for x in socks]
    qerr = open(os.path.join(W, "qemu.err"), "wb")
    qout = open(os.path.join(W, "qemu.raw"), "wb")   # defmt (semihosting), decoded only on failure
    cmd = ["qemu-system-arm", "-M", "netduinoplus2", "-nographic", "-monitor", "none",
           "-semihosting-config", "enable=on,target=native", "-kernel", elf]
    # nodelay on the link: QEMU writes a frame a byte at a time, and with Nagle's algorithm its
    # socket sent the first byte and held the rest until the wire's delayed ACK (40 ms): the daemon
    # got four frames at once and answered only the newest (measured: 1 frame in 4 answered)
    cmd += serial_args(link_sock, nodelay=True)
    for x in socks:
        cmd += serial_args(x)
    qemu = subprocess.Popen(cmd, stdout=qout, stderr=qerr,
                            pass_fds=[x.fileno() for x in [link_sock, *socks]],
                            preexec_fn=(lambda: fifo(PRIO["qemu"])) if rt else None)
    for x in [link_sock, *socks]:
        x.close()   # QEMU's now
    procs.append(qemu)
    for _ in range(200):
        try:
            lk = socket.create_connection(("127.0.0.1", link_port))
            break
        except OSError:
            time.sleep(0.05)
    else:
        raise SystemExit("cannot connect to QEMU's link port")
    lk.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    # ---- the daemon's pty (raw before anyone writes: no echo back into the link) ------------------
    master, slave = os.openpty()
    tty.setraw(slave)
    pty_path = os.ttyname(slave)
    wire = Wire(lk, master, PRIO["wire"] if rt else 0)
    threading.Thread(target=wire.up_loop, daemon=True).start()
    threading.Thread(target=wire.down_loop, daemon=True).start()
    log(f"QEMU pid {qemu.pid}; link 127.0.0.1:{link_port} <-> wire <-> {pty_path}; sensors {ports}")

    derr = open(os.path.join(W, "daemon.err"), "w")
    c = [daemon, "run", "--port", pty_path, "--baud", "230400", "--duration-s", f"{stream_end + 30:.0f}"]
    if rt:
        c += ["--realtime", str(PRIO["daemon"]), "--mlock"]
    if args.record:
        c += ["--record", os.path.join(W, "daemon.cap")]
    d = subprocess.Popen(c, stdout=subprocess.DEVNULL, stderr=derr)
    procs.append(d)
    time.sleep(0.3)

    slog = os.path.join(W, "streamer.log")
    st = subprocess.Popen([sys.executable, os.path.abspath(__file__), "--stream", ",".join(map(str, ports)),
                           "--capture", cap_path, "--log", slog, "--end", repr(stream_end),
                           "--prio", str(PRIO["streamer"] if rt else 0)], stdout=subprocess.PIPE, text=True)
    procs.append(st)
    line = st.stdout.readline()
    if not line.startswith("T0 "):
        raise SystemExit(f"streamer did not start: {line!r}")
    t0 = float(line.split()[1])
    wire.quiet = [(t0 + b - args.quiet_before, t0 + b + args.quiet_after) for _, b in sched]
    log(f"streaming (daemon pid {d.pid}, streamer pid {st.pid})")

    def at(ts):
        dt = t0 + ts - time.monotonic()
        if dt > 0:
            time.sleep(dt)

    stops = []   # (t_stop, t_cont) host monotonic, as signalled
    for a, b in sched:
        at(a)
        os.kill(d.pid, signal.SIGSTOP)
        ts = time.monotonic()
        log(f"SIGSTOP ({b - a:.0f} s)")
        at(b)
        os.kill(d.pid, signal.SIGCONT)
        tc = time.monotonic()
        stops.append((ts, tc))
        log("SIGCONT")
    at(stream_end - 0.8)
    d.send_signal(signal.SIGTERM)   # the daemon stops; the MCU's frames go on for the last sighting
    t_end = time.monotonic()
    shut_down(d, st, wire, qemu, rt)
    v = dict(up=wire.up, down=wire.down, quiet=wire.quiet, events=events, slog=slog, stops=stops,
             t_end=t_end, stalls=stalls, elf=elf, rt=rt)
    with open(os.path.join(W, "run.pickle"), "wb") as f:   # for --analyse
        pickle.dump(v, f)
    return analyse(W, v)


def analyse(W, v):
    up, down, quiet_w, events, slog = v["up"], v["down"], v["quiet"], v["events"], v["slog"]
    stops, t_end, stalls, elf, rt = v["stops"], v["t_end"], v["stalls"], v["elf"], v["rt"]
    frames_raw, crc_fail, skipped = parse_frames([(t, b) for t, b, _, _ in up])
    fr = [Frame(t, f) for t, f in frames_raw]
    cmds = parse_commands(down)
    imu_w = {}
    with open(slog) as f:
        for ln, (_, s, b) in zip(f, events):
            if s == 0:
                imu_w[b] = float(ln.split()[2])
    # The MCU clock - the host clock, C: a frame's IMU message began arriving at the MCU (f.m) after
    # the streamer wrote it (w) and before the wire read the frame (f.t): f.t + C >= f.m >= w + C,
    # so C lies in [C_lo, C_hi] = [max(f.m - f.t), min(f.m - w)] (QEMU without -icount: its virtual
    # clock is the host's).
    C_lo = max(f.m - f.t for f in fr)
    with_w = [f for f in fr if f.imu in imu_w]
    C_hi = min(f.m - imu_w[f.imu] for f in with_w)
    # The slowest IMU delivery (write -> the MCU's first-byte time), an upper bound on it:
    deliv = [f.m - imu_w[f.imu] - C_lo for f in with_w]
    D_in = max(deliv) + VALIDATE_SLACK_S
    check("clock offset MCU - host (bounds from the frames and the streamer's writes)", C_lo <= C_hi + 1e-6,
          f"C in [{C_lo:.6f}, {C_hi:.6f}] s (width {1e3 * (C_hi - C_lo):.3f} ms); IMU delivery into the MCU "
          f"{dist([1e3 * x for x in deliv], fmt='.3f')} (upper bounds); asserted C_lo <= C_hi")

    # Each command: the frame it answers (by seq and IMU time, among the frames the wire saw), its
    # age at the MCU's validation. Lower bound: handed to QEMU's socket (ta) at MCU time >= ta +
    # C_lo. Upper bound: sent by tb, then delivered within D_in (the slowest IMU delivery measured +
    # VALIDATE_SLACK_S for the main loop's validation), on MCU time <= tb + C_hi + D_in.
    sent = {}
    for k, f in enumerate(fr):
        sent[(f.seq, f.mcu_us)] = k
    rows = []
    for ta, tb, seq, ft, mode in cmds:
        k = sent.get((seq, ft))
        lo = ta + C_lo - ft / 1e6
        hi = tb + C_hi + D_in - ft / 1e6
        rows.append(dict(ta=ta, tb=tb, seq=seq, ft=ft, mode=mode, k=k, lo=lo, hi=hi,
                         sure=k is None or lo > MAX_AGE_S, maybe=hi > MAX_AGE_S))
    unknown = [r for r in rows if r["k"] is None]
    check("every command answers a frame the MCU sent", not unknown,
          f"{len(rows)} commands, {len(unknown)} answering no frame the wire saw")

    rej = [(f.m, f.mux_val) for f in fr if f.mux_id == MUX_REJECTED]
    # Before the first stall: every command is fresh or counted (the counter is 0 at the MCU's boot)
    ts0 = stops[0][0]
    first = [r for r in rows if r["ta"] < ts0 + 0.1]
    r0 = (0.0, 0)
    r1 = next((x for x in rej if x[0] > ts0 + C_hi + 0.1), None)
    sure = [r for r in first if r["sure"]]
    maybe = [r for r in first if r["maybe"] and not r["sure"]]
    dr = (r1[1] - r0[1]) % 65536 if r1 else None
    ok = dr is not None and len(sure) <= dr <= len(sure) + len(maybe)
    check("before the stalls", ok,
          f"{len(first)} commands, {len(sure)} surely and {len(maybe)} possibly stale "
          f"{[(r['seq'], round(1e3 * r['lo'], 1), round(1e3 * r['hi'], 1)) for r in sure + maybe][:6]} (ms); "
          f"CommandsRejected 0 at boot -> {r1[1] if r1 else '?'} (+{dr}); asserted rejected in "
          f"[sure, sure + possibly]")
    stall_figs = []
    for n, ((ts, tc), L) in enumerate(zip(stops, stalls)):
        t_next = stops[n + 1][0] if n + 1 < len(stops) else t_end
        # The counter's sightings: the first one built 0.1 s into this stall and the first 0.1 s
        # into the next (or after the daemon's end): no command arrives around either.
        r0 = next((x for x in rej if x[0] > ts + C_hi + 0.1), None)
        r1 = next((x for x in rej if x[0] > t_next + C_hi + 0.1), None)
        win = [r for r in rows if ts - 0.05 < r["ta"] < t_next + 0.1]
        sure = [r for r in win if r["sure"]]
        maybe = [r for r in win if r["maybe"] and not r["sure"]]
        applied = [r for r in win if not r["sure"]]
        dr = (r1[1] - r0[1]) % 65536 if r0 and r1 else None
        # the wire during the stall: frames QEMU sent, bytes the pty refused, bytes of the quiet
        up_st = [(t, len(b), w, q) for t, b, w, q in up if ts <= t < tc]
        overrun = sum(nb - w for t, nb, w, q in up_st if not q)
        quiet_b = sum(len(b) for t, b, w, q in up if q and ts <= t < tc + 2)
        n_fr = sum(1 for f in fr if ts <= f.t < tc)
        # frames while no fresh command can be in force: from 0.1 s into the stall to 20 ms before
        # the first command that may be fresh arrived (a frame is built within 20 ms of its IMU time)
        first_fresh = next((r for r in win if r["ta"] > tc and not r["sure"]), None)
        t_ff = first_fresh["ta"] + C_lo if first_fresh else None
        dark = [f for f in fr if ts + C_hi + 0.1 < f.m and (t_ff is None or f.m + 0.02 < t_ff)]
        dark_auto = [f for f in dark if f.mode == 1]
        back = next((f for f in fr if t_ff and f.m >= t_ff and f.mode == 1), None)
        q_end = quiet_w[n][1] if quiet_w else tc
        back_s = (back.m - C_lo - q_end) if back else None
        auto_after = [f for f in fr if back and back.m <= f.m < t_next + C_lo]
        n_auto = sum(1 for f in auto_after if f.mode == 1)
        worst_lo = max((r["lo"] for r in applied), default=float("nan"))
        worst_hi = max((r["hi"] for r in applied), default=float("nan"))
        # a stale answer is certain only with the quiet (without it, it is the backlog drain's)
        need = 1 if quiet_w and quiet_w[n][1] - quiet_w[n][0] > 0 else 0
        ok = (dr is not None and len(sure) >= need and len(sure) <= dr <= len(sure) + len(maybe)
              and not dark_auto and back is not None and back_s <= RESUME_WITHIN
              and n_fr >= 0.95 * 75 * L)
        stale_txt = ", ".join(f"seq {r['seq']} mode {r['mode']} {1e3 * r['lo']:.0f} ms old" for r in sure[:6])
        stale_txt += "; possibly: " + ", ".join(f"seq {r['seq']} {1e3 * r['lo']:.1f}..{1e3 * r['hi']:.1f} ms"
                                                for r in maybe[:6])
        check(f"{L:.0f} s stall", ok,
              f"MCU sent {n_fr} frames while the daemon was stopped ({n_fr / L:.1f}/s: not frozen); the wire "
              f"dropped {overrun} B (pty full) + {quiet_b} B (quiet); after SIGCONT {len(win)} commands: "
              f"{len(sure)} surely stale [{stale_txt}], {len(maybe)} possibly; CommandsRejected "
              f"{r0[1] if r0 else '?'} -> {r1[1] if r1 else '?'} (+{dr}); {len(dark)} frames with no fresh "
              f"command possible, {len(dark_auto)} autonomous (the surely stale commands arriving then: "
              f"{sum(1 for r in sure if t_ff is None or r['ta'] + C_lo < t_ff)}, autonomous "
              f"{sum(1 for r in sure if r['mode'] == 1 and (t_ff is None or r['ta'] + C_lo < t_ff))}); autonomous again "
              f"{'never' if back is None else f'{back_s:.2f} s after the quiet'} ({n_auto} of "
              f"{len(auto_after)} frames after); commands not surely stale: age <= {1e3 * worst_lo:.1f} ms "
              f"(lower bound), <= {1e3 * worst_hi:.1f} ms (upper); asserted: >= {need} surely stale, rejected in "
              f"[sure, sure + possibly], no autonomous frame without a fresh command, autonomous within "
              f"{RESUME_WITHIN} s of the quiet's end, >= 95 % of 75 frames/s")
        stall_figs.append((L, len(sure), dr, worst_lo, worst_hi, overrun, quiet_b))

    # Every command: its age at the MCU. Applied ones (not surely stale) must be fresh, up to the
    # bound's width: surely-fresh (hi <= 40 ms) or in the possibly-stale band, counted above.
    fresh_rows = [r for r in rows if not r["sure"]]
    lo_ms = [1e3 * r["lo"] for r in fresh_rows]
    hi_ms = [1e3 * r["hi"] for r in fresh_rows]
    amb = [r for r in fresh_rows if r["maybe"]]
    check("age at the MCU of the commands not surely stale", None,
          f"lower bounds {dist(lo_ms)}; upper bounds {dist(hi_ms)}; {len(amb)} of {len(fresh_rows)} with "
          f"an upper bound over 40 ms (possibly stale: the counter windows above allow for them)")
    total_rej = (rej[-1][1] - rej[0][1]) % 65536 if rej else None
    n_sure = sum(1 for r in rows if r["sure"])
    check("whole run", None, f"{len(fr)} frames ({crc_fail} CRC failures, {skipped} bytes skipped: the "
          f"wire's drops cut frames only on the daemon's side), {len(rows)} commands, {n_sure} surely "
          f"stale, CommandsRejected +{total_rej}; scheduling {'SCHED_FIFO' if rt else 'normal'}, "
          f"load {open('/proc/loadavg').read().split()[0]}")
    print("\nstall  stale-refused  CommandsRejected  worst-applied-age(lo/hi ms)  dropped(pty full/quiet B)")
    for L, s, dr, wl, wh, o, q in stall_figs:
        print(f"{L:5.0f}  {s:13d}  {dr!s:>16}  {1e3 * wl:13.1f} / {1e3 * wh:5.1f}  {o:12d} / {q}")
    failed = [n for n, ok, _ in results if ok is False]
    print(f"\n{sum(1 for r in results if r[1])} passed, {len(failed)} failed; total "
          f"{time.monotonic() - T_START:.1f} s")
    if failed:
        print("FAILED: " + ", ".join(failed))
        tail = subprocess.run(["defmt-print", "-e", elf], stdin=open(os.path.join(W, "qemu.raw"), "rb"),
                              capture_output=True, text=True).stdout if shutil.which("defmt-print") else ""
        print("---- tail of the defmt log ----\n" + "\n".join(tail.splitlines()[-15:]))
        print("---- tail of the daemon's log ----\n" + open(os.path.join(W, "daemon.err")).read()[-2000:])
        return 1
    return 0


def shut_down(daemon, streamer, wire, qemu, rt):
    """After the daemon's SIGTERM: waits for it and the streamer, lets the wire drain the MCU's
    last frames, stops the wire and QEMU, and leaves the real-time class (radio.py's run too)."""
    daemon.wait(timeout=10)
    streamer.wait(timeout=30)
    time.sleep(0.3)
    wire.stop = True
    qemu.send_signal(signal.SIGTERM)
    qemu.wait(timeout=10)
    if rt:
        normal()
    log("QEMU stopped; analysing")


def cleanup():
    for p in procs:
        if p.poll() is None:
            try:
                os.kill(p.pid, signal.SIGCONT)
                os.kill(p.pid, signal.SIGKILL)
                p.wait(timeout=5)
            except Exception:
                pass


def run_main(main):
    """A QEMU check's entry point (this one's and radio.py's): exits with main()'s status, 2 on an
    exception (its traceback printed), every process in `procs` killed either way."""
    rc = 2
    try:
        rc = main()
    except BaseException:
        import traceback
        traceback.print_exc()
        rc = 2
    finally:
        cleanup()
    sys.exit(rc)


T_START = time.monotonic()
if __name__ == "__main__":
    run_main(main)
