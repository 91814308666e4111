#!/usr/bin/env bash
# The real-GPU check, run from an unpacked package (made by benches/gpu-pack.sh) on a machine
# with a GPU driver and nothing else: no Rust, no network, no Vulkan loader needed.
#
#   ./run.sh OUTDIR                     # every part, every packaged scene, at most 300 s
#   LIMIT_S=200 ./run.sh OUTDIR         # a tighter cap on the whole run
#   SCENES=cornell-box,bunny ./run.sh OUTDIR
#
# It unpacks the packaged Vulkan loader into a private temporary folder (never over /), finds
# the vendor's Vulkan ICD, prints the adapter, then runs `sahbvh gpu-check`, which writes
# OUTDIR/gpu-check.md and OUTDIR/gpu-check.json after every row (a run stopped by the cap
# still leaves both readable) and OUTDIR/run.log. Exits non-zero when a GPU tree differs from
# the CPU's, a part failed, or the cap stopped the run.
#
# Knobs (environment): LIMIT_S (300), SCENES, CONFIGS ("default;paper"), PLANNING (host,gpu),
# WARM (10), FRAMES (30), FRAME_SCENES (sponza,dragon), TRACE_SCENES (conference),
# SIZE (1920x1080), EXTREMES (1; 0 skips them), LOADER (package; "system" uses the machine's
# libvulkan), VK_ICD_FILENAMES / VK_DRIVER_FILES (an ICD of your choice), WGPU_ADAPTER_NAME.
set -u

here=$(cd "$(dirname "$0")" && pwd)
if [ $# -ne 1 ]; then
  echo "usage: $0 OUTDIR" >&2
  exit 2
fi
LIMIT_S=${LIMIT_S:-300}
case "$LIMIT_S" in
  '' | *[!0-9]*) echo "run.sh: LIMIT_S must be a whole number of seconds (got '$LIMIT_S')" >&2; exit 2 ;;
esac
start=$(date +%s)
mkdir -p "$1" || exit 2
out=$(cd "$1" && pwd)
log="$out/run.log"
: >"$log"
say() { echo "run.sh: $*" | tee -a "$log"; }

private=$(mktemp -d "${TMPDIR:-/tmp}/sahbvh-gpu-check.XXXXXX") || exit 2
trap 'rm -rf "$private"' EXIT
# Some drivers' window-system layers complain without one; nothing is displayed.
export XDG_RUNTIME_DIR="$private/xdg"
mkdir -p -m 700 "$XDG_RUNTIME_DIR"
env_args=()

# The binary's glibc needs against the machine's.
needed=$(cat "$here/glibc-needed" 2>/dev/null || echo unknown)
have=$(getconf GNU_LIBC_VERSION 2>/dev/null | awk '{print $2}')
say "glibc: the binary needs $needed, this machine has ${have:-unknown}"
if [ -n "$have" ] && [ "$needed" != unknown ] &&
  [ "$(printf '%s\n%s\n' "${needed#GLIBC_}" "$have" | sort -V | head -n1)" != "${needed#GLIBC_}" ]; then
  say "error: this machine's glibc $have is older than the $needed the binary was linked against"
  exit 2
fi
env_args+=(--env "glibc=$have")

# 1. The Vulkan loader, unpacked from the packaged .debs into the private folder.
if [ "${LOADER:-package}" = system ]; then
  say "Vulkan loader: the machine's (LOADER=system)"
  env_args+=(--env "loader=system")
else
  root="$private/root"
  mkdir -p "$root"
  for deb in "$here"/debs/*.deb; do
    [ -e "$deb" ] || { say "error: no .deb files in $here/debs"; exit 2; }
    if command -v dpkg-deb >/dev/null 2>&1; then
      dpkg-deb -x "$deb" "$root" || { say "error: cannot unpack $deb"; exit 2; }
    elif command -v ar >/dev/null 2>&1; then
      # A .deb is an ar archive; its files are in data.tar.*.
      (cd "$private" && ar x "$deb" && tar -xf data.tar.* -C "$root" && rm -f data.tar.* control.tar.* debian-binary) ||
        { say "error: cannot unpack $deb with ar and tar"; exit 2; }
    else
      say "error: neither dpkg-deb nor ar is installed to unpack $deb (or set LOADER=system)"
      exit 2
    fi
  done
  libdirs=$(find "$root" -name 'libvulkan.so.1*' -printf '%h\n' | sort -u | tr '\n' ':')
  if [ -z "$libdirs" ]; then
    say "error: the packaged debs hold no libvulkan.so.1"
    exit 2
  fi
  export LD_LIBRARY_PATH="${libdirs%:}${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
  loader=$(find "$root" -name 'libvulkan.so.1' | head -n1)
  say "Vulkan loader: $loader (unpacked from $(cd "$here/debs" && ls ./*.deb | tr '\n' ' '))"
  env_args+=(--env "loader=$(basename "$(readlink -f "$loader")") (packaged)")
fi
# Container images put the NVIDIA driver's libraries here.
for d in /usr/local/nvidia/lib64 /usr/local/nvidia/lib; do
  [ -d "$d" ] && export LD_LIBRARY_PATH="${LD_LIBRARY_PATH:+$LD_LIBRARY_PATH:}$d"
done

# 2. The vendor's ICD: the one given, else NVIDIA's, else every ICD found (the loader asks each
# for devices; wgpu then prefers a hardware adapter to Mesa's software lavapipe).
icd="${VK_ICD_FILENAMES:-${VK_DRIVER_FILES:-}}"
if [ -z "$icd" ]; then
  dirs="/usr/share/vulkan/icd.d /etc/vulkan/icd.d /usr/local/share/vulkan/icd.d
        /usr/local/nvidia/share/vulkan/icd.d /usr/local/nvidia/icd.d /usr/local/etc/vulkan/icd.d
        /opt/nvidia/share/vulkan/icd.d"
  # shellcheck disable=SC2086
  all=$( (find $dirs -maxdepth 1 -name '*.json' 2>/dev/null
    find /usr /etc /opt -maxdepth 6 -name 'nvidia_icd*.json' 2>/dev/null) | sort -u)
  icd=$(echo "$all" | grep -m1 '/nvidia_icd[^/]*\.json$')
  if [ -z "$icd" ]; then
    # A driver whose ICD file the image left out: write one for its Vulkan library.
    nvlib=$( (ldconfig -p 2>/dev/null | awk '/libGLX_nvidia\.so\.0 /{print $NF}'
      find /usr/lib /usr/lib64 /usr/local/nvidia -maxdepth 3 -name 'libGLX_nvidia.so.0' 2>/dev/null) | head -n1)
    if [ -n "$nvlib" ]; then
      icd="$private/nvidia_icd.json"
      printf '{"file_format_version":"1.0.0","ICD":{"library_path":"%s","api_version":"1.3.0"}}\n' "$nvlib" >"$icd"
      say "no NVIDIA ICD file found; wrote $icd for $nvlib"
    fi
  fi
  [ -z "$icd" ] && icd=$(echo "$all" | grep -v '^$' | tr '\n' ':' | sed 's/:$//')
fi
if [ -z "$icd" ]; then
  say "error: no Vulkan ICD (*.json) found in the usual places nor any nvidia_icd*.json under /usr, /etc, /opt; set VK_ICD_FILENAMES"
  exit 2
fi
export VK_ICD_FILENAMES="$icd" VK_DRIVER_FILES="$icd"
say "Vulkan ICD: ${icd//:/, }"
env_args+=(--env "icd=$icd")
if command -v nvidia-smi >/dev/null 2>&1; then
  smi=$(nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader 2>/dev/null | head -n1)
  [ -n "$smi" ] && { say "nvidia-smi: $smi"; env_args+=(--env "nvidia_smi=$smi"); }
fi
env_args+=(--env "cpu=$(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ *//') x$(nproc)")

# 3. The check, under the cap: the binary gets LIMIT_S less 15 s as its --limit-s and skips the
# parts that would start after it; `timeout` stops one that overruns LIMIT_S.
elapsed=$(($(date +%s) - start))
left=$((LIMIT_S - elapsed))
# `timeout 0` would mean no limit at all.
[ "$left" -lt 1 ] && left=1
inner=$((left - 15))
[ "$inner" -lt 1 ] && inner=1
args=(gpu-check --out "$out" --scenes-dir "$here/scenes" --limit-s "$inner" "${env_args[@]}")
[ -n "${SCENES:-}" ] && args+=(--scenes "$SCENES")
[ -n "${CONFIGS:-}" ] && args+=(--configs "$CONFIGS")
[ -n "${PLANNING:-}" ] && args+=(--planning "$PLANNING")
[ -n "${WARM:-}" ] && args+=(--warm "$WARM")
[ -n "${FRAMES:-}" ] && args+=(--frames "$FRAMES")
[ -n "${FRAME_SCENES:-}" ] && args+=(--frame-scenes "$FRAME_SCENES")
[ -n "${TRACE_SCENES:-}" ] && args+=(--trace-scenes "$TRACE_SCENES")
[ -n "${SIZE:-}" ] && args+=(--size "$SIZE")
[ "${EXTREMES:-1}" = 0 ] && args+=(--no-extremes)
say "running: sahbvh ${args[*]}"
timeout -k 10 "$left" "$here/bin/sahbvh" "${args[@]}" 2>&1 | tee -a "$log"
rc=${PIPESTATUS[0]}
if [ "$rc" -eq 124 ] || [ "$rc" -eq 137 ]; then
  msg="stopped by the ${LIMIT_S} s cap (LIMIT_S) in the middle of a part; the tables hold what was measured until then"
  say "$msg"
  [ -f "$out/gpu-check.md" ] && printf '\n**%s.**\n' "$msg" >>"$out/gpu-check.md"
fi
say "exit $rc after $(($(date +%s) - start)) s; report: $out/gpu-check.md, $out/gpu-check.json"
exit "$rc"
