#!/usr/bin/env bash
# Builds the Pinocchio timing program against the headers and libraries of the `pin` wheel.
# Needs: pip install pin cmeel-eigen cmeel-urdfdom-headers (the wheel ships neither Eigen nor
# urdfdom headers), g++.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
prefix="$(python3 -c 'import pinocchio, os; p = pinocchio.__file__; print(p[: p.index("cmeel.prefix") + len("cmeel.prefix")])')"
out="${1:-/tmp/pinocchio-bench}"
# The wheel is built for generic x86-64 with Eigen's default 16-byte alignment. With
# MARCH=-march=native Eigen's alignment must stay at 16 (the flags below), but on this machine
# such a binary still crashed in ~Model (pin 4.1.0), so the default is the wheel's own generic
# target. The timed algorithms run inside libpinocchio_default.so (explicit instantiations)
# either way, so the flag hardly changes Pinocchio's figures.
march="${MARCH:-}"
g++ -O3 $march -DNDEBUG -DEIGEN_MAX_ALIGN_BYTES=16 -DEIGEN_MAX_STATIC_ALIGN_BYTES=16 -std=c++17 \
  -DPINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION -DPINOCCHIO_WITH_URDFDOM \
  -DBOOST_MPL_LIMIT_LIST_SIZE=30 -DBOOST_MPL_LIMIT_VECTOR_SIZE=30 \
  -DBOOST_MPL_CFG_NO_PREPROCESSED_HEADERS -DBOOST_FUSION_INVOKE_MAX_ARITY=12 \
  -I"$prefix/include" -I"$prefix/include/eigen3" -I"$prefix/include/urdfdom_headers" \
  "$here/main.cpp" -o "$out" \
  -L"$prefix/lib" -Wl,-rpath,"$prefix/lib" \
  -lpinocchio_parsers -lpinocchio_default -lurdfdom_model -lboost_filesystem -lboost_serialization
echo "$out"
