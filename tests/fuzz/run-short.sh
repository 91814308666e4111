#!/usr/bin/env bash
# Runs every fuzz target briefly (default 60 s each; FUZZ_SECONDS=N to change) and fails on
# the first crash. libFuzzer needs `-Z` flags, which the stable toolchain accepts under
# RUSTC_BOOTSTRAP=1; cargo-fuzz is installed when missing.
#
# A long run of one target, e.g. 8 hours on all cores, keeping the corpus between runs:
#   RUSTC_BOOTSTRAP=1 cargo fuzz run --fuzz-dir tests/fuzz build_soup -- \
#     -max_total_time=28800 -jobs=$(nproc) -workers=$(nproc) -max_len=8192
# A crash leaves its input in tests/fuzz/artifacts/<target>/; replay it with
#   RUSTC_BOOTSTRAP=1 cargo fuzz run --fuzz-dir tests/fuzz <target> tests/fuzz/artifacts/<target>/<file>
# and, once fixed, keep it as tests/fuzz/regressions/<target>/<name>: `cargo test` replays every
# file there (the root test binary compiles tests/fuzz/src/lib.rs as its module fuzz_inputs).
set -euo pipefail
cd "$(dirname "$0")/../.."
export RUSTC_BOOTSTRAP=1
seconds="${FUZZ_SECONDS:-60}"
command -v cargo-fuzz >/dev/null || cargo install cargo-fuzz --locked
cargo fuzz build --fuzz-dir tests/fuzz
# Seeds for the scene parser from the bundled Cornell box (CC BY 3.0, scenes/cornell-box):
# plain and gzipped, with its MTL as `m.mtl` (the layout of sahbvh_fuzz::scene_parse).
seeds=tests/fuzz/corpus/scene_parse
mkdir -p "$seeds"
box=scenes/cornell-box/CornellBox-Original
{ printf '\000'; sed 's/^mtllib .*/mtllib m.mtl/' "$box.obj"; printf '\377'; cat "$box.mtl"; } >"$seeds/seed-cornell"
{ printf '\001'; sed 's/^mtllib .*/mtllib m.mtl/' "$box.obj" | gzip -c; } >"$seeds/seed-cornell-gz"
for target in $(cargo fuzz list --fuzz-dir tests/fuzz); do
  echo "== $target: ${seconds} s"
  log="$(mktemp)"
  # The kept inputs seed every run (read only: new finds go to corpus/<target>).
  mkdir -p "tests/fuzz/corpus/$target"
  if ! cargo fuzz run --fuzz-dir tests/fuzz "$target" "tests/fuzz/corpus/$target" \
      "tests/fuzz/regressions/$target" -- \
      -max_total_time="$seconds" -max_len=8192 -print_final_stats=1 >"$log" 2>&1; then
    tail -n 60 "$log"
    echo "== $target: CRASH (input saved under tests/fuzz/artifacts/$target/)"
    exit 1
  fi
  grep -E '^(Done|stat::number_of_executed_units|stat::peak_rss_mb|#[0-9]+ +DONE)' "$log" || true
  rm -f "$log"
done
echo "== all targets ran without a crash"
