#!/usr/bin/env bash
# GPU check of issue #10 for a session that is lent a GPU machine (no network, no Rust
# toolchain there): build here, carry the binaries, run the parity tests and the benchmark there.
#
#   1. Here, from the repository root (needs the release build's toolchain; apt-get for the
#      Vulkan loader package):
#        echo /.gpu-check/ >> .git/info/exclude     # once per checkout
#        pipeline/gpu/device-check.sh pack
#      builds the release `sdevo` and the GPU test binaries, strips them into one archive
#      .gpu-check/bundle.tar.xz with sdevo's shared libraries (training/bundle_libs.sh) and
#      downloads the Vulkan loader (libvulkan1) there; prints the size (with the tree it must
#      stay under 64 MiB).
#   2. On the device machine, with the device tool:
#        run(command = "bash pipeline/gpu/device-check.sh run", carry = [".gpu-check"],
#            timeout_s = 540)
#      Everything it writes lands under $OUT: adapter.txt (nvidia-smi, the adapter wgpu opens),
#      parity.log, frontend.log, fp16.log, gpu_track.log (the test binaries' output),
#      gpu_track_fp16.log (the tracker test with SDEVO_GPU_CORR=fp16),
#      corr_fp16.txt (fp16 against fp32 correlation data: bytes and ms, at 640×480 with a
#      12-frame ring and with the tracker's 32-frame ring), bench.json
#      (`sdevo bench --backend both --size both --json`, 640×480: machine, adapter, driver,
#      shader-f16, per-module ms), summary.txt. About 4–6
#      minutes on an H100 (the CPU side of the benchmark and the CPU tracker run dominate).
#   Here, `pipeline/gpu/device-check.sh run` runs the same steps on whatever adapter exists
#   (lavapipe): with OUT unset it writes to .gpu-check/out; BENCH_ARGS overrides the benchmark's
#   size arguments (e.g. "--height 60 --width 80 --edges 200 --rounds 1") for a quick check.
set -uo pipefail
cd "$(dirname "$0")/../.."
PACK=.gpu-check

pack() {
  set -e
  local target="${CARGO_TARGET_DIR:-target}"
  cargo build --release --bin sdevo
  cargo build --release -p pipeline-gpu --example corr_fp16
  # The test binaries: cargo prints their paths as JSON (one "executable" per test target).
  local list
  list=$(cargo test --release --no-run --message-format=json -p pipeline-gpu --test parity --test frontend --test fp16 2>/dev/null;
         cargo test --release --no-run --message-format=json --test gpu_track 2>/dev/null)
  mkdir -p "$PACK"
  rm -rf "$PACK"/*.bin "$PACK"/sdevo "$PACK"/corr_fp16 "$PACK"/sdevo-libs.tar.xz "$PACK"/out "$PACK"/bundle.tar.xz
  # The binaries and sdevo's shared libraries (HDF5 and what it pulls in: the device image
  # lacks them) travel as one xz archive (≈ 49 MB raw would not fit beside the tree).
  local stage
  stage=$(mktemp -d)
  strip -o "$stage/sdevo" "$target/release/sdevo"
  training/bundle_libs.sh "$target/release/sdevo" "$stage/lib"
  strip -o "$stage/corr_fp16" "$target/release/examples/corr_fp16"
  for name in parity frontend fp16 gpu_track; do
    local exe
    exe=$(printf '%s\n' "$list" | grep '"executable":"[^"]*/'"$name"'-[0-9a-f]*"' |
          sed 's/.*"executable":"\([^"]*\)".*/\1/' | tail -n 1)
    [ -n "$exe" ] || { echo "no test binary for $name" >&2; exit 1; }
    strip -o "$stage/$name.bin" "$exe"
  done
  tar -C "$stage" -cJf "$PACK/bundle.tar.xz" .
  rm -rf "$stage"
  # The Vulkan loader, for a machine without one (unpacked there only when missing).
  if ! ls "$PACK"/libvulkan1_*.deb >/dev/null 2>&1; then
    (cd "$PACK" && apt-get -oAPT::Architecture=amd64 download libvulkan1) ||
      echo "warning: could not download libvulkan1; the device must have a Vulkan loader" >&2
  fi
  du -sh "$PACK"
  local kib
  kib=$(du -sk "$PACK" | cut -f1)
  if [ "$kib" -gt 60000 ]; then
    echo "$PACK is ${kib} KiB: over what the device tool carries (64 MiB with the tree)" >&2
    exit 1
  fi
}

run() {
  local out="${OUT:-$PACK/out}"
  mkdir -p "$out"
  local bin
  bin=$(mktemp -d)
  tar -C "$bin" -xJf "$PACK/bundle.tar.xz" || { echo "$PACK/bundle.tar.xz missing: run '$0 pack' first" >&2; exit 1; }
  for f in sdevo corr_fp16 parity.bin frontend.bin fp16.bin gpu_track.bin; do
    [ -x "$bin/$f" ] || { echo "$f missing from $PACK/bundle.tar.xz: run '$0 pack' again" >&2; exit 1; }
  done
  export LD_LIBRARY_PATH="$bin/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
  if ! ldconfig -p | grep -q 'libvulkan\.so\.1'; then
    for f in "$PACK"/*.deb; do [ -e "$f" ] && dpkg -x "$f" /; done
    ldconfig
  fi
  # NVIDIA's Vulkan driver manifest where the loader does not find it by itself.
  local icd=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
  if [ -z "${VK_DRIVER_FILES:-}" ] && [ -f "$icd" ]; then
    export VK_DRIVER_FILES="$icd"
  fi
  local sdevo="$bin/sdevo"
  local status=0
  {
    date -u
    nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv 2>&1 || true
    "$sdevo" --version
  } >"$out/adapter.txt" 2>&1
  # Parity tests: the network modules, the tracker's front end, the whole tracker.
  for t in parity frontend fp16 gpu_track; do
    local t0=$SECONDS
    SDEVO_BIN="$sdevo" timeout 300 "$bin/$t.bin" --nocapture --test-threads 1 >"$out/$t.log" 2>&1
    local rc=$?
    echo "$t: exit $rc, $((SECONDS - t0)) s" | tee -a "$out/summary.txt"
    [ $rc -eq 0 ] || status=1
  done
  # The whole tracker again with the fp16 correlation data and voxel grids (informative where
  # the adapter lacks shader-f16: the GPU run then fails to start and the test says so).
  local t0=$SECONDS
  SDEVO_GPU_CORR=fp16 SDEVO_BIN="$sdevo" timeout 300 "$bin/gpu_track.bin" --nocapture \
    >"$out/gpu_track_fp16.log" 2>&1
  echo "gpu_track (SDEVO_GPU_CORR=fp16): exit $?, $((SECONDS - t0)) s" | tee -a "$out/summary.txt"
  # fp16 against fp32 correlation data (an adapter without shader-f16 says so and exits 1).
  for a in "480 640 1000 12 7" "480 640 2600 32 7"; do
    # shellcheck disable=SC2086
    local crc
    {
      echo "corr_fp16 $a"
      timeout 120 "$bin/corr_fp16" $a 2>&1 | grep -v XDG_RUNTIME_DIR
      crc=${PIPESTATUS[0]}
    } >>"$out/corr_fp16.txt"
    # Informative only (a ring past the adapter's binding limit is an error, not a failure).
    echo "corr_fp16 $a: exit $crc" | tee -a "$out/summary.txt"
  done
  # Per-module milliseconds on both backends, official and lite sizes.
  # shellcheck disable=SC2086
  timeout 240 "$sdevo" bench --backend both --size both ${BENCH_ARGS:-} --json \
    >"$out/bench.json" 2>"$out/bench.err"
  local rc=$?
  echo "bench --json: exit $rc" | tee -a "$out/summary.txt"
  [ $rc -eq 0 ] || status=1
  cat "$out/summary.txt"
  return $status
}

case "${1:-}" in
  pack) pack ;;
  run) run ;;
  *) echo "usage: $0 pack|run (see the header)" >&2; exit 2 ;;
esac
