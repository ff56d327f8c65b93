#!/usr/bin/env python3
"""Soak: the real `nav-daemon run` on a pty, fed a long simulated flight's sensor frames at the
link's full speed, its memory watched (issue 12, docs/reliability.md).

    python3 tests/soak.py                       # 1 h of simulated hover at 921600 baud
    python3 tests/soak.py --simulated-s 120     # a short one

1. `heli-sim fly --scenario hover --duration S --baud B` makes the flight; its `link.cap` holds
   every sensor frame the virtual MCU sent (source 16, docs/capture-format.md: this script reads the
   format independently of `crates/capture`).
2. The frames go into a pty at the link's wire speed (B baud, 10 bit times a byte: 794 frames/s at
   921600, 10.6× the 75 Hz the MCU sends them), so an hour of flight takes 5.7 min. The daemon
   reads them through its real serialport code, runs its loop on each and answers on the same pty.
3. Every `--sample-s` seconds of wall time the daemon's resident memory (VmRSS, /proc) is sampled.
4. At the end the daemon is stopped with SIGTERM; its summary line says how many frames it decoded.

Pass: every frame sent was decoded (0 lost, 0 CRC errors, 0 bytes dropped) and the resident memory
after the first tenth of the run grew by less than `--rss-growth-kib` (default 512 KiB) to the end.
Exit status 0 on pass. The figures are printed; docs/reliability.md has the last measured ones.
"""
import argparse
import os
import pty
import re
import select
import signal
import struct
import subprocess
import sys
import tempfile
import termios
import threading
import time
import tty

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
FRAME_LEN = 116
LINK_TO_BOARD = 16


def cargo_build():
    subprocess.run(
        ["cargo", "build", "--release", "--locked", "-q", "-p", "heli-sim", "-p", "nav-daemon"],
        cwd=ROOT,
        check=True,
    )


def link_bytes(path):
    """The MCU → board bytes of a capture (docs/capture-format.md), in order."""
    with open(path, "rb") as f:
        data = f.read()
    if data[:8] != b"HELICAP1":
        sys.exit(f"{path}: not a capture (magic {data[:8]!r})")
    (header_len,) = struct.unpack_from("<H", data, 10)
    out = bytearray()
    at = header_len
    while at < len(data):
        if at + 11 > len(data):
            sys.exit(f"{path}: record at byte {at} truncated")
        _t_ns, source, length = struct.unpack_from("<QBH", data, at)
        payload = data[at + 11 : at + 11 + length]
        if len(payload) != length:
            sys.exit(f"{path}: record at byte {at} truncated")
        if source == LINK_TO_BOARD:
            out += payload
        at += 11 + length
    return bytes(out)


def rss_kib(pid):
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except FileNotFoundError:
        return None
    return None


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--simulated-s", type=float, default=3600.0)
    ap.add_argument("--baud", type=int, default=921600)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--sample-s", type=float, default=5.0)
    ap.add_argument("--rss-growth-kib", type=int, default=512)
    ap.add_argument("--keep", help="directory for the flight (default: a temporary one)")
    args = ap.parse_args()

    cargo_build()
    sim = os.path.join(ROOT, "target", "release", "heli-sim")
    daemon = os.path.join(ROOT, "target", "release", "nav-daemon")
    out = args.keep or tempfile.mkdtemp(prefix="heli-soak-")
    t0 = time.monotonic()
    subprocess.run(
        [sim, "fly", "--scenario", "hover", "--duration", str(args.simulated_s), "--seed", str(args.seed),
         "--baud", str(args.baud), "--out", out],
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    stream = link_bytes(os.path.join(out, "link.cap"))
    frames_sent = stream.count(b"\xa5\x5a\x01")  # sync + version: an upper bound, checked below
    print(f"flight: {args.simulated_s:.0f} s simulated in {time.monotonic() - t0:.1f} s wall, "
          f"{len(stream)} link bytes, {len(stream) // FRAME_LEN} frames")

    master, slave = pty.openpty()
    tty.setraw(slave)
    attrs = termios.tcgetattr(slave)
    # The pty ignores the speed; the daemon sets it through serialport as on a UART.
    termios.tcsetattr(slave, termios.TCSANOW, attrs)
    slave_path = os.ttyname(slave)
    proc = subprocess.Popen(
        [daemon, "run", "--port", slave_path, "--baud", str(args.baud)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env={**os.environ, "RUST_LOG": "info"},
    )
    # Drain the daemon's log as a journal would: a reader that stops reading would block it.
    log_lines = []
    drain = threading.Thread(target=lambda: log_lines.extend(proc.stderr), daemon=True)
    drain.start()
    time.sleep(0.5)
    bytes_per_s = args.baud / 10.0
    chunk = FRAME_LEN
    answers = 0
    samples = []
    start = time.monotonic()
    next_sample = start
    sent = 0
    while sent < len(stream):
        now = time.monotonic()
        due = int((now - start) * bytes_per_s)
        if due > sent:
            n = min(due - sent, 64 * chunk, len(stream) - sent)
            os.write(master, stream[sent : sent + n])
            sent += n
        r, _, _ = select.select([master], [], [], 0.001)
        if r:
            answers += len(os.read(master, 65536))
        if now >= next_sample:
            samples.append((now - start, rss_kib(proc.pid)))
            next_sample += args.sample_s
    # Let the daemon finish the last frames, then stop it.
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        r, _, _ = select.select([master], [], [], 0.05)
        if r:
            answers += len(os.read(master, 65536))
    samples.append((time.monotonic() - start, rss_kib(proc.pid)))
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=30)
    drain.join(timeout=5)
    err = b"".join(log_lines).decode(errors="replace")
    wall = time.monotonic() - start
    m = re.findall(r"(\d+) frames, (\d+) commands, (\d+) CRC errors, (\d+) bytes dropped", err)
    if not m:
        print(err[-2000:])
        sys.exit("no summary line from the daemon")
    decoded, commands, crc, dropped = map(int, m[-1])
    expected = len(stream) // FRAME_LEN
    rss = [kib for _, kib in samples if kib is not None]
    settle = rss[max(1, len(rss) // 10)] if len(rss) > 2 else rss[0]
    growth = rss[-1] - settle
    print(f"daemon: {decoded} of {expected} frames decoded ({expected - decoded} lost), {crc} CRC errors, "
          f"{dropped} bytes dropped, {commands} commands ({answers} bytes back), {wall:.0f} s wall "
          f"({args.simulated_s / wall:.1f}x real time)")
    print(f"resident memory: {rss[0]} KiB at start, {settle} KiB after the first tenth, {max(rss)} KiB peak, "
          f"{rss[-1]} KiB at the end ({growth:+d} KiB); {len(rss)} samples")
    ok = decoded == expected and frames_sent >= expected and crc == 0 and dropped == 0 \
        and growth < args.rss_growth_kib
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
