#!/usr/bin/env bash
# Every test of the project, from a fresh machine: installs what is missing, then builds and checks
# everything. This is the README's test command; .ci/run calls it.
#
#   FUZZ_SECONDS=N   length of the short fuzz campaign per target (default 5; 0 = corpus replay only)
set -euo pipefail
cd "$(dirname "$0")/.."
step() { printf '\n==> %s\n' "$*"; }

step "toolchain (rust-toolchain.toml: 1.95.0 + thumbv7em-none-eabihf)"
# RUSTUP_AUTO_INSTALL=0 on our machines: the toolchain file's target is not installed implicitly.
rustup toolchain install
# Debian packages: libclang for bindgen (the PX4 EKF2 peer, heli-peer-px4), QEMU 7.2 for the
# emulated end-to-end test.
need=()
dpkg -s libclang-dev >/dev/null 2>&1 || need+=(libclang-dev)
command -v qemu-system-arm >/dev/null 2>&1 || need+=(qemu-system-arm)
if [ ${#need[@]} -gt 0 ]; then
    step "installing ${need[*]} (Debian)"
    apt-get update -qq && apt-get install -y -qq "${need[@]}"
fi
if ! command -v cargo-fuzz >/dev/null 2>&1; then
    step "installing cargo-fuzz"
    cargo install cargo-fuzz --locked --version 0.13.2
fi

step "format (the workspace, the board image and the fuzz targets, each its own workspace)"
cargo fmt --all --check
(cd firmware-mcu/board && cargo fmt --check)
(cd tests/fuzz && cargo fmt --check)

step "clippy (warnings are errors; protocol and sensors forbid unwrap/expect/panic/indexing on input)"
cargo clippy --workspace --all-targets --locked -- -D warnings
# … and the simulator with PX4 EKF2 as its third column (feature px4).
cargo clippy -p heli-sim --all-targets --features px4 --locked -- -D warnings

step "no_std crates build for the MCU"
cargo build --locked --target thumbv7em-none-eabihf -p heli-protocol -p heli-sensors -p firmware-mcu

step "board images (STM32F405 hardware and QEMU emulator), no warnings allowed"
board_log=$(mktemp)
bash firmware-mcu/board/build-image.sh 2>&1 | tee "$board_log" | grep -E '^[[:space:]]+[0-9]+[[:space:]]+[0-9]+[[:space:]]+[0-9]+|\.bin$|^(warning|error)' || true
if grep -qE '^(warning|error)' "$board_log"; then
    grep -E -A8 '^(warning|error)' "$board_log"
    echo "the board image build has warnings or errors"
    exit 1
fi

step "unit, property and cross-crate tests (the simulator with its PX4 EKF2 column)"
# sympy (PyPI, pinned): the generated Jacobian's test re-runs crates/model/codegen/jacobian.py and
# compares its output with the committed file (skipped, and said so, without it).
python3 -c "import sympy; assert sympy.__version__ == '1.14.0'" >/dev/null 2>&1 || python3 -m pip install -q sympy==1.14.0 || python3 -m pip install -q --break-system-packages sympy==1.14.0
cargo test --workspace --locked --features heli-sim/px4
# A simulator built without EKF2 refuses --peer-px4 with a clear error.
cargo test --locked -q -p heli-sim --test peer

step "README main job (hover, 300 s simulated) and the decoder on the bundled sample"
out=$(mktemp -d)
cargo run --locked -q --release -p heli-sim -- fly --scenario hover --out "$out/hover" 2>/dev/null
test -s "$out/hover/report.json"
cargo run --locked -q -p nav-daemon -- decode tests/data/sample-link.bin > /dev/null

step "fuzz targets: build, replay the committed corpus, short campaign"
fuzz_seconds=${FUZZ_SECONDS:-5}
(
    cd tests/fuzz
    cargo fuzz build -s none
    log=$(mktemp)
    run() { # target, libFuzzer args...: fails with the fuzzer's log tail on a crash
        if ! cargo fuzz run -s none "$@" >"$log" 2>&1; then
            tail -n 40 "$log"
            echo "fuzz target $1 failed"
            exit 1
        fi
    }
    for target in $(cargo fuzz list); do
        corpus=corpus/$target
        run "$target" "$corpus" -- -runs=0
        echo "$target: corpus of $(ls "$corpus" | wc -l) inputs replayed"
        if [ "$fuzz_seconds" -gt 0 ]; then
            # New inputs go to a scratch dir: the committed corpus changes only by hand (cmin).
            scratch=$(mktemp -d)
            run "$target" "$scratch" "$corpus" -- -max_total_time="$fuzz_seconds" -print_final_stats=1
            echo "$target: $(grep -o 'number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$') inputs run in ${fuzz_seconds} s, no crash"
            rm -rf "$scratch"
        fi
    done
)

step "ground station (issue 14): pymavlink against heli-sim fly --mavlink (3 seeds) and nav-daemon run on a pty"
# pymavlink from PyPI, the MAVLink 2 client every ground station script uses; ~45 s (real time).
python3 -c "import pymavlink" >/dev/null 2>&1 || python3 -m pip install -q pymavlink==2.4.50 || python3 -m pip install -q --break-system-packages pymavlink==2.4.50
python3 tests/mavlink/ground_station.py

step "servo failover under QEMU (issue 12, finding 7): the main loop hangs, the pilot gets the servos"
bash firmware-mcu/board/stall-check.sh 2>&1 | grep -E '^(stall-check|warning|error)'

step "emulated end-to-end (QEMU 7.2 netduinoplus2): the emulator image, sensor captures, nav-daemon on a pty"
# Builds the emulator image, nav-daemon and heli-sim (--locked) if needed; ~45 s of emulated flight.
python3 tests/qemu/run.py

step "daemon stalls under QEMU (issue 12): SIGSTOP 2, 4, 8, 30 s; no command applied more than 40 ms after its frame"
# The same builds (no-ops but for re-linking the two images); ~75 s of emulation, ~80-100 s in all.
python3 tests/qemu/stall.py

step "radio under QEMU (issue 14): the daemon's MAVLink relayed on UART5, garbage up the link, the MCU's own heartbeat after the kill"
# The same builds (no-ops but for re-linking); pymavlink from the ground-station step; ~27 s of emulation.
python3 tests/qemu/radio.py
echo
echo "all tests passed"
