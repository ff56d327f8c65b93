#!/usr/bin/env bash
# QEMU check of the interrupt-level servo failover (issue 12, finding 7; docs/firmware.md, "Reset,
# boot and a stalled main loop"): builds the emulator image with the test-only feature `stall-test`
# (the main loop hangs 2 s after boot), runs it 4 s in QEMU 7.2 and checks the defmt log:
#   - the boot reports the reset cause and the servo timers' start;
#   - no takeover while the main loop runs (health lines: takeovers=0);
#   - after the hang, exactly one takeover, at least 40 ms (the failsafe time) after the main loop's
#     last servo write and within 1 s (QEMU's TIM5 model is slow and host-timed: 45-82 ms measured).
# The board before the failover has no takeover at all, so this fails on it. QEMU models no IWDG,
# so the watchdog reset that would follow on hardware is not part of the check.
# Needs what build-image.sh needs, plus qemu-system-arm and defmt-print. Leaves the stall image in
# images/firmware-board-stall.elf; the shipped images are not touched (build-image.sh rebuilds
# target/.../firmware-board for them).
set -euo pipefail
cd "$(dirname "$0")"
command -v defmt-print >/dev/null || cargo install defmt-print --locked --version 1.2.0
cargo build --release --locked --features emulator,stall-test
mkdir -p images
elf=images/firmware-board-stall.elf
cp ../../target/thumbv7em-none-eabihf/release/firmware-board "$elf"
raw=$(mktemp)
log=$(mktemp)
trap 'rm -f "$raw" "$log"' EXIT
timeout 4 qemu-system-arm -M netduinoplus2 -nographic -monitor none \
    -semihosting-config enable=on,target=native -kernel "$elf" \
    -serial null -serial null -serial null -serial null >"$raw" || [ $? -eq 124 ]
defmt-print -e "$elf" <"$raw" >"$log"
python3 - "$log" <<'EOF'
import re, sys
log = open(sys.argv[1]).read()
def fail(msg):
    print(log[-3000:])
    sys.exit(f"stall-check FAILED: {msg}")
if not re.search(r"reset: RCC_CSR=0x[0-9a-f]{8} watchdog reset=(true|false); servo timers running at \d+ us", log):
    fail("no reset/servo-timer line at boot")
hang = re.search(r"^(\d+\.\d+) WARN\s+stall-test: main loop hangs now", log, re.M)
if not hang:
    fail("the main loop did not hang (stall-test)")
before = re.findall(r"^(\d+\.\d+) INFO\s+health \d+: .*takeovers=(\d+)", log, re.M)
if not before or any(int(n) != 0 for t, n in before):
    fail(f"takeovers while the main loop ran: {before}")
takeovers = re.findall(r"^(\d+\.\d+) WARN\s+failover: main loop silent since (\d+) us, servos to the pilot \[([\d, ]+)\] \(takeover (\d+)\)", log, re.M)
if len(takeovers) != 1:
    fail(f"expected one takeover after the hang, got {len(takeovers)}")
t, since, widths, n = takeovers[0]
after_ms = (float(t) * 1e6 - int(since)) / 1e3
if not (40.0 <= after_ms <= 1000.0):
    fail(f"takeover {after_ms:.1f} ms after the last servo write, expected 40 ms .. 1 s")
print(f"stall-check: main loop hung at {hang.group(1)} s; servos to the pilot [{widths}] {after_ms:.1f} ms "
      f"after its last servo write (takeover {n}); {len(before)} health lines before it with takeovers=0")
EOF
