#!/bin/bash
# Labels the VM's current placement of its two vCPUs before a 2-thread measurement:
# cache-line round trip between them (~100-120 ns: the fast phase; 400-1000 ns: the slow one,
# where the 2-thread Newton iteration takes 0.58-0.71 ms instead of 0.36-0.38) and each vCPU's
# FMA throughput alone and together (equal in both phases on the session-8 machine).
set -euo pipefail
cd "$(dirname "$0")"
out=${TMPDIR:-/tmp}/kairos-host-probe
mkdir -p "$out"
gcc -O2 -pthread pingpong.c -o "$out/pingpong"
gcc -O2 -pthread fma_pair.c -o "$out/fma_pair"
"$out/pingpong"
"$out/fma_pair"
