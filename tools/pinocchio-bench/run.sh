#!/usr/bin/env bash
# Side-by-side timing of Pinocchio (the `pin` wheel, from C++) and kairos-rbd on the same
# 20000 random A1 states, median per call. Run on demand (not in CI):
#   pip install pin cmeel-eigen cmeel-urdfdom-headers && tools/pinocchio-bench/run.sh
# Writes docs/bench/rbd-pinocchio.md. Pin both runs to one core with taskset if possible.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
n="${N_STATES:-20000}"
bin="${PINOCCHIO_BENCH_BIN:-/tmp/pinocchio-bench}"
states="$(mktemp /tmp/pinbench-states.XXXXXX)"
[ -x "$bin" ] || "$here/build.sh" "$bin"
target="${CARGO_TARGET_DIR:-/tmp/kairos-pinocchio-bench-target}"
CARGO_TARGET_DIR="$target" cargo build --release -j2 --manifest-path "$here/rust/Cargo.toml"
pin_out="$(taskset -c 1 "$bin" "$repo/configs/a1/a1.urdf" "$n" "$states" 2>/dev/null || "$bin" "$repo/configs/a1/a1.urdf" "$n" "$states")"
kai_out="$(taskset -c 1 "$target/release/kairos-pinocchio-bench" "$repo/configs/a1/a1.urdf" "$states" 2>/dev/null \
  || "$target/release/kairos-pinocchio-bench" "$repo/configs/a1/a1.urdf" "$states")"
rm -f "$states"
version="$(echo "$pin_out" | awk '$1=="pinocchio_version"{print $2}')"
out="$repo/docs/bench/rbd-pinocchio.md"
mkdir -p "$(dirname "$out")"
{
  echo "# kairos-rbd vs Pinocchio $version (A1, free-flyer root)"
  echo
  echo "Command: \`tools/pinocchio-bench/run.sh\` (N_STATES=$n), $(date -u +%Y-%m-%dT%H:%MZ), $(nproc) vCPU,"
  echo "$(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs). Same states for both; one untimed"
  echo "warm-up pass, then one timed call per state (steady clock); median [p10, p90] in ns,"
  echo "clock overhead included in both. Pinocchio: the \`pin\` wheel's libpinocchio_default.so"
  echo "(generic x86-64) called from C++ (\`tools/pinocchio-bench/build.sh\`); kairos built with"
  echo "cargo --release, no target-cpu flags (also generic x86-64). Load average at the end of"
  echo "the run: $(cut -d' ' -f1-3 /proc/loadavg) (other jobs on the machine disturb both sides alike)."
  echo
  echo "| algorithm | kairos median [p10, p90] ns | Pinocchio median [p10, p90] ns | kairos / Pinocchio |"
  echo "| --- | --- | --- | --- |"
  join <(echo "$kai_out" | grep -v pinocchio_version | sort) <(echo "$pin_out" | grep -v pinocchio_version | sort) |
    awk '{printf "| %s | %.0f [%.0f, %.0f] | %.0f [%.0f, %.0f] | %.2f |\n", $1, $2, $3, $4, $5, $6, $7, $2/$5}'
  echo
  echo "kairos only (no Pinocchio counterpart timed here), same states and method:"
  echo
  echo "| algorithm | kairos median [p10, p90] ns |"
  echo "| --- | --- |"
  echo "$kai_out" | awk '$1 ~ /^kairos_only_/ {sub("kairos_only_", "", $1); printf "| %s | %.0f [%.0f, %.0f] |\n", $1, $2, $3, $4}'
} > "$out"
cat "$out"
