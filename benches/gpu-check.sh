#!/usr/bin/env bash
# GPU check: on every scene in ../shared/scenes, build on the GPU and on the CPU, compare the two
# trees bit for bit (`sahbvh diff`), time REPEAT more builds of each, and print a table per GPU
# planning mode (host: one round trip per level; gpu: the GPU plans the levels, indirect
# dispatch): scene, triangles, GPU build ms (host wall) and per stage (GPU timestamps), CPU build
# ms, identical yes/no. Exits non-zero when a tree differs or a scene fails.
#
# Meant for a real GPU (sized to finish in under 5 minutes on an H100 machine). It also runs on
# lavapipe, but slowly (conference and dragon take minutes each there) and its times mean
# nothing for performance.
#
#   benches/gpu-check.sh                 # every scene, 3 timed repeats
#   REPEAT=5 benches/gpu-check.sh        # more repeats
#   PLANNING="gpu" benches/gpu-check.sh  # one planning mode only
#   CONFIGS="paper" benches/gpu-check.sh  # build configs (default: "default paper")
#   SCENES_DIR=/data/scenes benches/gpu-check.sh
#   WGPU_ADAPTER_NAME=... benches/gpu-check.sh   # pick an adapter (wgpu's variable)
set -euo pipefail
cd "$(dirname "$0")/.."

SCENES_DIR="${SCENES_DIR:-../shared/scenes}"
REPEAT="${REPEAT:-3}"
PLANNING="${PLANNING:-host gpu}"
# Whole-run cap, so that a hung driver cannot eat a machine lease.
LIMIT_S="${LIMIT_S:-280}"

if [ ! -d "$SCENES_DIR" ]; then
  echo "gpu-check: no scene folder at $SCENES_DIR (set SCENES_DIR)" >&2
  exit 2
fi
# Smallest file first: a broken backend shows up on the quick scenes.
mapfile -t scenes < <(find -L "$SCENES_DIR" -name '*.obj.gz' -printf '%s %p\n' | sort -n | cut -d' ' -f2-)
if [ "${#scenes[@]}" -eq 0 ]; then
  echo "gpu-check: no .obj.gz scenes under $SCENES_DIR" >&2
  exit 2
fi

cargo build --release -q -p sahbvh --bin sahbvh
echo "gpu-check: ${#scenes[@]} scenes, $REPEAT timed repeats, at most ${LIMIT_S}s"
if command -v nvidia-smi >/dev/null 2>&1; then
  nvidia-smi --query-gpu=name,driver_version --format=csv,noheader || true
fi

status=0
start=$SECONDS
for config in ${CONFIGS:-default paper}; do
for planning in $PLANNING; do
  left=$((LIMIT_S - (SECONDS - start)))
  if [ "$left" -le 0 ]; then
    echo "gpu-check: no time left for $config config, $planning planning (LIMIT_S=${LIMIT_S})" >&2
    status=124
    break 2
  fi
  echo
  echo "== $config config, $planning planning"
  run=0
  timeout --signal=INT "$left" ./target/release/sahbvh diff --quiet --planning "$planning" \
    --config "$config" --repeat "$REPEAT" "${scenes[@]}" || run=$?
  if [ "$run" -eq 124 ]; then
    echo "gpu-check: stopped after ${LIMIT_S}s in all (LIMIT_S); the table above is incomplete" >&2
  fi
  [ "$run" -ne 0 ] && status=$run
done
done
exit "$status"
