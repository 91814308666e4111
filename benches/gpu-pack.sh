#!/usr/bin/env bash
# Packs the real-GPU check into DIR, for a machine with a GPU driver and nothing else (no Rust,
# no crates, no network, no ../shared): the `sahbvh` binary built with the `ship` profile (no
# debug info, stripped), the Vulkan loader packages (`apt-get download`: libvulkan1, which
# wgpu opens at run time so `ldd` cannot show it, and whatever `ldd` shows beyond glibc and
# libgcc), the shared scenes, and run.sh (from benches/gpu-package/run.sh). Prints the size of
# DIR and fails when it is above 56 MiB. On the GPU machine: `DIR/run.sh OUTDIR`; see
# docs/gpu-check.md.
#
#   benches/gpu-pack.sh gpu-pack                 # build (profile ship) and pack into ./gpu-pack
#   PROFILE=release benches/gpu-pack.sh DIR      # another cargo profile (stripped when copied)
#   SAHBVH_BIN=target/debug/sahbvh benches/gpu-pack.sh DIR   # pack this binary, no build
#   SCENES_DIR=/data/scenes benches/gpu-pack.sh DIR
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
if [ $# -ne 1 ]; then
  echo "usage: $0 DIR" >&2
  exit 2
fi
PROFILE=${PROFILE:-ship}
SCENES_DIR=${SCENES_DIR:-$repo/../shared/scenes}
MAX_BYTES=$((56 * 1024 * 1024))

mkdir -p "$1"
dir=$(cd "$1" && pwd)
marker="$dir/.sahbvh-gpu-pack"
if [ -n "$(ls -A "$dir")" ] && [ ! -e "$marker" ]; then
  echo "gpu-pack: $dir is neither empty nor an earlier package; refusing to write into it" >&2
  exit 2
fi
if [ ! -d "$SCENES_DIR" ]; then
  echo "gpu-pack: no scene folder at $SCENES_DIR (set SCENES_DIR)" >&2
  exit 2
fi
rm -rf "$dir/bin" "$dir/debs" "$dir/scenes" "$dir/run.sh" "$dir/glibc-needed" "$dir/PACKAGE"
touch "$marker"
mkdir -p "$dir/bin" "$dir/debs"

# The binary.
if [ -n "${SAHBVH_BIN:-}" ]; then
  bin=$SAHBVH_BIN
else
  (cd "$repo" && cargo build --profile "$PROFILE" -p sahbvh --bin sahbvh)
  sub=$PROFILE
  [ "$PROFILE" = dev ] && sub=debug
  bin="$repo/target/$sub/sahbvh"
fi
[ -x "$bin" ] || { echo "gpu-pack: no binary at $bin" >&2; exit 2; }
if command -v objcopy >/dev/null 2>&1; then
  objcopy --strip-all "$bin" "$dir/bin/sahbvh"
else
  cp "$bin" "$dir/bin/sahbvh"
fi
chmod 755 "$dir/bin/sahbvh"
# The newest glibc symbol version it links against: run.sh compares it with the machine's.
grep -ao 'GLIBC_2\.[0-9]*' "$dir/bin/sahbvh" | sort -uV | tail -n1 >"$dir/glibc-needed"

# The Vulkan loader, plus any library ldd shows outside the C runtime every Linux has.
packages=(libvulkan1)
while read -r lib; do
  case "$(basename "$lib")" in
    libc.so.* | libm.so.* | libgcc_s.so.* | libpthread.so.* | libdl.so.* | librt.so.* | ld-linux*) continue ;;
  esac
  pkg=$(dpkg -S "$(readlink -f "$lib")" 2>/dev/null | head -n1 | cut -d: -f1) || true
  if [ -z "$pkg" ]; then
    echo "gpu-pack: $lib (needed by the binary) belongs to no Debian package; not packed" >&2
    exit 1
  fi
  packages+=("$pkg")
done < <(ldd "$dir/bin/sahbvh" | awk '/=> \//{print $3}')
(cd "$dir/debs" && apt-get download "${packages[@]}" 2>&1 | grep -v -e '^W: Download is performed unsandboxed' -e '^Get:' -e '^Fetched' || true)
for p in "${packages[@]}"; do
  ls "$dir/debs/${p}_"*.deb >/dev/null 2>&1 || { echo "gpu-pack: apt-get download $p failed (network, apt lists?)" >&2; exit 1; }
done

# The scenes (copied, never committed: some are licensed for non-commercial use only).
mkdir -p "$dir/scenes"
cp -rL "$SCENES_DIR"/. "$dir/scenes/"
chmod -R u+w "$dir/scenes"

install -m 755 "$repo/benches/gpu-package/run.sh" "$dir/run.sh"
{
  echo "sahbvh real-GPU check package"
  echo "commit: $(git -C "$repo" rev-parse --short HEAD 2>/dev/null || echo unknown)$(git -C "$repo" diff --quiet 2>/dev/null || echo ' (with uncommitted changes)')"
  echo "packed: $(date -u '+%Y-%m-%d %H:%M UTC') on $(uname -m)"
  echo "binary: $bin ($([ -n "${SAHBVH_BIN:-}" ] && echo "given by SAHBVH_BIN" || echo "profile $PROFILE")), needs $(cat "$dir/glibc-needed")"
  echo "debs: $(cd "$dir/debs" && ls)"
  echo "run: ./run.sh OUTDIR   (see docs/gpu-check.md in the repository)"
} >"$dir/PACKAGE"

bytes=$(du -sb "$dir" | cut -f1)
mib=$(awk -v b="$bytes" 'BEGIN { printf "%.1f", b / 1048576 }')
echo "gpu-pack: $dir is $mib MiB ($bytes bytes): binary $(du -sh "$dir/bin/sahbvh" | cut -f1), scenes $(du -sh "$dir/scenes" | cut -f1), debs $(du -sh "$dir/debs" | cut -f1)"
if [ "$bytes" -gt "$MAX_BYTES" ]; then
  echo "gpu-pack: $dir is above the 56 MiB a package may take" >&2
  exit 1
fi
