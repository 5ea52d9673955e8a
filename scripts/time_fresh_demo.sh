#!/usr/bin/env bash
# How long a new user waits for the demo, part by part, on this machine:
#
#   scripts/time_fresh_demo.sh [WORK_DIR]
#
# Clones this repository into WORK_DIR (default: a new temporary folder) with an empty cache and
# times, one after the other: the set-up (Debian packages if missing, the venv, pip), the body
# build (the first `body-info`), the decoder kernel's build (the first SCALE frame of a 1-frame
# points render) and then `make demo` itself. Prints one line per part and the total. Run it
# with nothing else on the CPU; with SCALE_RENDER_CPU=avx2 and the variables of
# smplpix.hardware.AVX2_ENVIRONMENT it times a fast machine's AVX2-only path.
set -euo pipefail
REPO=$(cd "$(dirname "$0")/.." && pwd)
WORK=${1:-$(mktemp -d)}
mkdir -p "$WORK"
export SCALE_RENDER_CACHE="$WORK/cache"
git clone -q "$REPO" "$WORK/fresh"
cd "$WORK/fresh"
seconds() { local start=$1; echo $(( $(date +%s) - start )); }
began=$(date +%s)
t=$(date +%s); make setup >"$WORK/setup.log" 2>&1; setup=$(seconds "$t")
t=$(date +%s); .venv/bin/scale-render body-info >"$WORK/body.log" 2>&1; body=$(seconds "$t")
t=$(date +%s)
.venv/bin/scale-render render --motion scale_render/assets/motion/131_01.bvh --mode points --frames 0:1 \
    --size 64 --out "$WORK/kernel.mp4" >"$WORK/kernel.log" 2>&1
kernel=$(seconds "$t")
t=$(date +%s); make demo OUT="$WORK/demo" >"$WORK/demo.log" 2>&1; demo=$(seconds "$t")
echo "set-up (apt if missing, venv, pip): ${setup} s"
echo "body build (first body-info): ${body} s"
echo "kernel build + first render start-up (1-frame render): ${kernel} s"
echo "make demo: ${demo} s ($(tail -1 "$WORK/demo.log"))"
echo "fresh clone → demo videos written: $(seconds "$began") s"
