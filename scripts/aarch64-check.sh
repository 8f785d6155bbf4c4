#!/usr/bin/env bash
# The vehicle install on 64-bit ARM, run under emulation: an arm64 Debian trixie root (mmdebstrap
# --variant=extract: nothing runs while it is built) with a static qemu-aarch64 (trixie's, 10.x: it shows
# the guest an ARM /proc/cpuinfo; bookworm's 7.2 shows the host's), the vehicle wheel and the aarch64
# wheels of its dependencies (fetched here: pip download --platform ... --only-binary=:all:).
# Inside it: the CPU features, sonar-detect on val frames (the default model, fast), --precision auto,
# sonar-replay --help, sonar-proposald --demo until it has answered two frames. The proposals are
# compared with this machine's (x86) on the same frames: exit 1 on any difference beyond the tolerance.
#
#   bash scripts/aarch64-check.sh            # root (chroot, mount); cache: $AARCH64_CACHE
#
# Environment: AARCH64_CACHE (default ~/.cache/sonar-aarch64: the root, qemu, the wheels),
# SONAR_DATA (default ../shared/data/watertank), AARCH64_FRAMES (val frames, default 4),
# PYTHON (the x86 reference: a python with this project installed, default .venv/bin/python).
set -euo pipefail
cd "$(dirname "$0")/.."
REPO=$PWD
CACHE=${AARCH64_CACHE:-$HOME/.cache/sonar-aarch64}
DATA=${SONAR_DATA:-../shared/data/watertank}
FRAMES=${AARCH64_FRAMES:-4}
PY=${PYTHON:-$REPO/.venv/bin/python}
SUITE=trixie
GUEST_PY=3.13 # trixie's python3
BOX_TOL=0.05  # px, on COCO [x, y, w, h] (sonar-detect rounds to 0.01 px)
SCORE_TOL=1e-4
t_start=$(date +%s)
say() { printf 'aarch64-check: %s\n' "$*"; }
[ "$(id -u)" = 0 ] || { say "needs root (mmdebstrap, chroot, mount)"; exit 2; }
[ -f "$DATA/splits/val.txt" ] || { say "no frames: $DATA/splits/val.txt (set SONAR_DATA)"; exit 2; }
mkdir -p "$CACHE"

if ! command -v mmdebstrap >/dev/null; then
    say "installing mmdebstrap (apt)"
    apt-get update -qq && apt-get install -y -qq mmdebstrap >/dev/null
fi

QEMU=$CACHE/qemu-aarch64-static
if [ ! -x "$QEMU" ]; then
    say "extracting trixie's static qemu-aarch64"
    rm -rf "$CACHE/qemu.tmp"
    mmdebstrap --quiet --variant=extract --architectures=amd64 --include=qemu-user-static \
        "$SUITE" "$CACHE/qemu.tmp"
    found=$(find "$CACHE/qemu.tmp/usr/bin" -name 'qemu-aarch64*' -type f | head -1)
    [ -n "$found" ] || { say "no qemu-aarch64 in trixie's qemu-user-static"; exit 2; }
    cp "$found" "$QEMU.tmp" && mv "$QEMU.tmp" "$QEMU" && rm -rf "$CACHE/qemu.tmp"
fi

ROOT=$CACHE/root
if [ ! -x "$ROOT/usr/bin/python3" ]; then
    say "building the arm64 $SUITE root (mmdebstrap --variant=extract)"
    rm -rf "$ROOT.tmp"
    mmdebstrap --quiet --variant=extract --architectures=arm64 \
        --include=python3,python3-venv,python3-pip,libstdc++6,libgcc-s1 "$SUITE" "$ROOT.tmp"
    for d in bin sbin lib; do # merged /usr, normally made by maintainer scripts that never ran
        [ -e "$ROOT.tmp/$d" ] || ln -s "usr/$d" "$ROOT.tmp/$d"
    done
    mkdir -p "$ROOT.tmp/proc" "$ROOT.tmp/sys" "$ROOT.tmp/dev" "$ROOT.tmp/tmp" "$ROOT.tmp/work" && chmod 1777 "$ROOT.tmp/tmp"
    mv "$ROOT.tmp" "$ROOT"
fi
cp "$QEMU" "$ROOT/usr/bin/qemu-aarch64-static"
mkdir -p "$ROOT/sys"
# Debian's pip imports requests, which loads the CA bundle that ca-certificates' maintainer script would
# have made (nothing is downloaded in the guest: --no-index).
mkdir -p "$ROOT/etc/ssl/certs" && cp /etc/ssl/certs/ca-certificates.crt "$ROOT/etc/ssl/certs/"

WHEELS=$CACHE/wheels
vers=$("$PY" -c 'import importlib.metadata as m; print(" ".join(f"{p}=={m.version(p)}" for p in ("numpy", "onnxruntime", "eclipse-zenoh")))')
if [ ! -f "$WHEELS/.done-${vers// /_}" ]; then
    say "fetching aarch64 wheels: $vers"
    "$PY" -m pip download -q --dest "$WHEELS" --only-binary=:all: --implementation cp \
        --python-version "$GUEST_PY" --platform manylinux_2_28_aarch64 --platform manylinux2014_aarch64 \
        --platform manylinux_2_17_aarch64 $vers
    touch "$WHEELS/.done-${vers// /_}"
fi
rm -rf "$CACHE/own" && "$PY" -m pip wheel -q --no-deps --no-build-isolation -w "$CACHE/own" "$REPO" 2>/dev/null \
    || "$PY" -m pip wheel -q --no-deps -w "$CACHE/own" "$REPO" >/dev/null 2>&1
wheel=$(ls "$CACHE"/own/sonar_proposals-*.whl)
say "wheel $(basename "$wheel"): $(stat -c %s "$wheel") bytes"
# The vehicle wheel holds protocol/ and runtime/ only (no checkpoints, no shore tools: tools/pyproject.toml);
# a stale build/ beside pyproject.toml would add what it holds.
extra=$("$PY" -c 'import sys, zipfile; print(" ".join(n for n in zipfile.ZipFile(sys.argv[1]).namelist() if n.endswith(".pt") or not n.startswith(("sonar_proposals/protocol/", "sonar_proposals/runtime/", "sonar_proposals-"))))' "$wheel")
[ -z "$extra" ] || { echo "aarch64-check: the vehicle wheel holds what the vehicle does not run: $extra (rm -rf $REPO/build?)" >&2; exit 1; }
[ "$(stat -c %s "$wheel")" -le 1700000 ] || { echo "aarch64-check: the vehicle wheel is over 1.7 MB (issue 33's goal)" >&2; exit 1; }

# The guest: mounts live in a private mount namespace, gone when it ends. It cannot start child aarch64
# programs (qemu-user runs one), so each tool runs as `python SCRIPT` and the venv is made without pip.
W=$ROOT/work
rm -rf "$W" && mkdir -p "$W/images" "$W/wheels"
cp "$WHEELS"/*.whl "$wheel" "$W/wheels/"
head -n "$FRAMES" "$DATA/splits/val.txt" > "$W/fast.txt"
while read -r stem; do cp "$DATA/images/$stem.png" "$W/images/"; done < "$W/fast.txt"
GUEST_ENV=(env -i PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin HOME=/root LANG=C.UTF-8 PYTHONDONTWRITEBYTECODE=1)
guest() { # guest COMMAND...: run in the arm64 root (qemu's "max" CPU), with a clean environment
    "${GUEST_ENV[@]}" unshare --mount --propagation private -- sh -c '
        root=$1; shift
        mount -t proc proc "$root/proc" && mount -t sysfs sys "$root/sys" && mount --rbind /dev "$root/dev"
        exec chroot "$root" /usr/bin/qemu-aarch64-static -cpu max "$@"' sh "$ROOT" "$@"
}
t0=$(date +%s)
guest /usr/bin/python3 -m venv --without-pip --system-site-packages /opt/venv
guest /opt/venv/bin/python -m pip -q install --no-index --no-compile --find-links /work/wheels \
    /work/wheels/"$(basename "$wheel")"
say "installed in the guest venv in $(($(date +%s) - t0)) s"
VPY=/opt/venv/bin/python
guest "$VPY" -c '
import platform
from sonar_proposals.runtime.cpu import read_cpuinfo
c = read_cpuinfo()
flags = " ".join(sorted(c.flags))
print(f"aarch64-check: guest {platform.machine()} python {platform.python_version()}; cpu simd={c.simd} "
      f"int8_dot={c.int8_dot} flags: {flags}")
import sys; sys.exit(0 if platform.machine() == "aarch64" and c.simd == "asimd" and c.int8_dot == "asimddp" else 1)
' || { say "FAIL: the guest does not see an ARM CPU with asimd and asimddp"; exit 1; }

t0=$(date +%s)
guest "$VPY" /opt/venv/bin/sonar-detect --images /work/images --list /work/fast.txt --model fast \
    --out /work/fast-arm.jsonl 2> "$W/fast-arm.log" || { cat "$W/fast-arm.log"; exit 1; }
say "guest sonar-detect: $(tail -1 "$W/fast-arm.log") ($(($(date +%s) - t0)) s with the load, emulated)"
# --precision auto: the bundled fast has no int8 variant (fp32; its trial picks the layout); tiny has one,
# which auto considers on this CPU (asimddp) and times against fp32 at load. That trial is skipped here:
# emulated, it takes minutes and says nothing about real ARM cores.
guest "$VPY" -c '
import logging, sys
logging.basicConfig(stream=sys.stdout, level=logging.INFO, format="aarch64-check: guest --precision auto: %(message)s")
from sonar_proposals.runtime.cpu import has_int8_dot
from sonar_proposals.runtime.engine import Engine
from sonar_proposals.runtime.loader import int8_variant, resolve_model_path
Engine("fast")
tiny = int8_variant(resolve_model_path("tiny"))
print(f"aarch64-check: guest --precision auto: tiny: {tiny.name} present={tiny.is_file()}, integer dot products="
      f"{has_int8_dot()}: int8 is tried against fp32 at load" if tiny.is_file() and has_int8_dot() else
      "aarch64-check: FAIL tiny: int8 not considered")
' 2>/dev/null | tee "$W/auto.log"
grep -q "fp32 plain\|fp32 blocked" "$W/auto.log" && ! grep -q FAIL "$W/auto.log" || { say "FAIL: --precision auto"; exit 1; }
guest "$VPY" /opt/venv/bin/sonar-replay --help > /dev/null && say "sonar-replay --help runs in the guest"
t0=$(date +%s)
timeout 300 "${GUEST_ENV[@]}" unshare --mount --propagation private -- sh -c '
    root=$1; mount -t proc proc "$root/proc" && mount -t sysfs sys "$root/sys" && mount --rbind /dev "$root/dev"
    exec chroot "$root" /usr/bin/qemu-aarch64-static -cpu max /opt/venv/bin/python \
        /opt/venv/bin/sonar-proposald --demo --demo-rate 2 --max-frames 2 --no-multicast-scouting' sh "$ROOT" \
    > "$W/demo.out" 2> "$W/demo.log" || { say "FAIL: sonar-proposald --demo"; cat "$W/demo.log"; exit 1; }
sed 's/^/aarch64-check: guest demo: /' "$W/demo.out"
[ "$(grep -c 'seq=' "$W/demo.out")" -ge 2 ] || { say "FAIL: the demo answered no frames"; exit 1; }
say "sonar-proposald --demo in the guest: 2 ProposalSets, exit 0, $(($(date +%s) - t0)) s (emulated)"

# The x86 reference, same wheel's code (this checkout), same frames.
"$PY" -m sonar_proposals.runtime.detect --images "$W/images" --list "$W/fast.txt" --model fast \
    --out "$W/fast-x86.jsonl" 2>/dev/null
rc=0
"$PY" - "$W" "$BOX_TOL" "$SCORE_TOL" <<'PY' || rc=1
import json, sys
import numpy as np
w, box_tol, score_tol = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
bad = 0
for name in ("fast",):
    arm = [json.loads(line) for line in open(f"{w}/{name}-arm.jsonl")]
    x86 = [json.loads(line) for line in open(f"{w}/{name}-x86.jsonl")]
    worst_box = worst_score = 0.0
    for a, b in zip(arm, x86, strict=True):
        pa, pb = np.array(a["proposals"], np.float64), np.array(b["proposals"], np.float64)
        if a["image"] != b["image"] or pa.shape != pb.shape:
            print(f"aarch64-check: FAIL {name} {a['image']}: {pa.shape} proposals on arm, {pb.shape} on x86")
            bad += 1
            continue
        worst_box = max(worst_box, float(np.abs(pa[:, :4] - pb[:, :4]).max(initial=0)))
        worst_score = max(worst_score, float(np.abs(pa[:, 4] - pb[:, 4]).max(initial=0)))
    ok = worst_box <= box_tol and worst_score <= score_tol
    bad += not ok
    n = sum(len(a["proposals"]) for a in arm)
    print(f"aarch64-check: {name} fp32, {len(arm)} frames, {n} proposals, rank by rank: largest difference "
          f"{worst_box:.3f} px (tolerance {box_tol}), score {worst_score:.2e} (tolerance {score_tol:.0e}): "
          f"{'ok' if ok else 'FAIL'}")
sys.exit(1 if bad else 0)
PY
say "done in $(($(date +%s) - t_start)) s"
exit $rc
