#!/usr/bin/env bash
# A prepared check for a machine with a real GPU and no Rust toolchain, in two halves:
#
#   bash benches/device.sh prepare   # here, with the toolchain: builds the binaries into
#                                    # .dev/ and fetches the Vulkan loader's packages into
#                                    # .gl/ (both ignored by git)
#   bash benches/device.sh run       # there, from the repo root, with .dev/ and .gl/
#                                    # copied along: adapters, the GPU audit, the paper-size
#                                    # step at batch 16 and 64, the conv layers, the GEMM
#                                    # tiles; every result written into $OUT
#
# Everything on the GPU machine runs from the binaries built here (x86-64, glibc 2.36: they
# run on newer systems), so it needs no toolchain. LOOPGAN_DEVICE_QUICK=1 runs the same
# commands at tiny shapes, to try the script on lavapipe before spending GPU time on it.
set -uo pipefail

prepare() {
    cargo build --release --bin loopgan --bench conv --bench gemm || exit 1
    mkdir -p .dev .gl /tmp/amd64/partial
    cp target/release/loopgan .dev/loopgan
    # the newest bench binaries cargo built (their names carry a hash)
    for b in conv gemm; do cp "$(ls -t target/release/deps/$b-* | grep -v '\.d$' | head -1)" ".dev/$b-bench"; done
    local o='-oAPT::Architecture=amd64 -oAPT::Architectures=amd64 -oDir::State::Lists=/tmp/amd64'
    # shellcheck disable=SC2086 # $o is several options
    if ! ls .gl/*.deb >/dev/null 2>&1; then
        apt-get $o update -qq && (cd .gl && apt-get $o download libvulkan1 libegl1 libglvnd0 libopengl0 libgl1 libglx0 libgles2)
    fi
    du -sh .dev .gl
    echo "next: copy the tree with .dev and .gl to the GPU machine and run 'bash benches/device.sh run' there"
}

run() {
    local out=${OUT:-target/device-out} bin=.dev/loopgan
    mkdir -p "$out"
    [ -x "$bin" ] || { echo "no $bin: run 'bash benches/device.sh prepare' first and copy .dev along"; exit 1; }
    if ls .gl/*.deb >/dev/null 2>&1 && ! ldconfig -p | grep -q libvulkan; then
        for f in .gl/*.deb; do dpkg -x "$f" /; done
        ldconfig
    fi
    # Mesa's loader complains on every command without a private runtime folder
    [ -n "${XDG_RUNTIME_DIR:-}" ] || { export XDG_RUNTIME_DIR=/tmp/xdg-$UID; mkdir -p -m 700 "$XDG_RUNTIME_DIR"; }
    if [ -f /usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json ]; then
        export VK_DRIVER_FILES=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
        export __EGL_VENDOR_LIBRARY_FILENAMES=/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json
    fi
    # paper size (3×64×64, base 64) unless quick; one file in $OUT per command
    local model=(--size 64x64 --channels 3 --base-channels 64) batches=(16 64) layers=(enc1 enc2 enc3 enc4 --direct)
    local gemm_size=(2048)
    if [ "${LOOPGAN_DEVICE_QUICK:-0}" = 1 ]; then
        model=(--size 32x32 --channels 1 --base-channels 8 --feature-dim 16 --reps 1)
        batches=(2)
        layers=(enc4)
        gemm_size=(256)
    fi
    {
        date -u
        nvidia-smi --query-gpu=name,memory.total,clocks.max.sm,clocks.max.mem,driver_version --format=csv 2>&1 || true
        nproc
    } >"$out/machine.txt"
    "$bin" adapters >"$out/adapters.txt" 2>&1
    echo "adapters: rc $?"
    local audit_batch=()
    [ "${LOOPGAN_DEVICE_QUICK:-0}" = 1 ] && audit_batch=(--batch 1)
    "$bin" audit --backend gpu "${audit_batch[@]}" >"$out/audit.txt" 2>&1
    echo "audit: rc $? ($(tail -1 "$out/audit.txt"))"
    for b in "${batches[@]}"; do
        "$bin" bench --backend gpu --batch "$b" "${model[@]}" >"$out/bench-b$b.txt" 2>&1
        echo "bench batch $b: rc $?"
    done
    .dev/conv-bench "${layers[@]}" >"$out/conv.txt" 2>&1
    echo "conv: rc $?"
    # the WGSL GEMM tiles side by side, the workgroup-tiled one among them
    .dev/gemm-bench "${gemm_size[@]}" >"$out/gemm.txt" 2>&1
    echo "gemm: rc $?"
    ls -la "$out"
}

case "${1:-}" in
    prepare) prepare ;;
    run) run ;;
    *)
        echo "usage: bash benches/device.sh prepare|run (see its first lines)"
        exit 2
        ;;
esac
