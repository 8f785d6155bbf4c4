"""The service's footprint on a vehicle: start-up, resident memory, CPU share of one core; then on paper
for a Raspberry Pi 4 and a Jetson Orin Nano.

    python benchmarks/footprint.py [--model fast --model tiny] [--seconds 20] [--size 320x480]

For each model: starts ``sonar-proposald`` (its own process, peer mode on 127.0.0.1, one worker) and
times start to the first ProposalSet (a frame is published as soon as the service matches); VmRSS
idle (``--idle`` s after that frame); then synthetic frames at 15 Hz and at 10 Hz for ``--seconds`` each:
the service's CPU time (utime + stime of /proc/PID/stat) over the wall time is its share of one core,
VmRSS at the end of each, the frames processed and dropped, and the median ``processing_ns`` of the
ProposalSets.

On paper: the models' multiply-accumulates per frame (export/macs.py, needs onnx: the train extra) and
the cores' peak fp32 rate, lanes x FMA pipes x clock (:data:`CORES`). Two estimates per frame: the
floor, MACs / peak (nothing runs faster), and this machine's CPU time a frame at 10 Hz (all of the
service's work: Zenoh, engine, publishing) scaled by the ratio of the peaks (the share of peak reached
here carried over, the non-network work scaled alike: optimistic for cores with smaller caches).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from service_latency import Bench, wait_for  # noqa: E402
from sonar_proposals.runtime.cpu import FP32_MACS_PER_CYCLE, read_cpuinfo  # noqa: E402
from sonar_proposals.runtime.replay import synth_config  # noqa: E402
from sonar_proposals.runtime.synth import synth_frame  # noqa: E402


@dataclass(frozen=True)
class Core:
    name: str
    ghz: float
    macs_per_cycle: int  # fp32 FMA lanes x pipes
    source: str

    @property
    def peak(self) -> float:
        return self.ghz * 1e9 * self.macs_per_cycle


# Both cores issue two 128-bit NEON FMLA (4 fp32 lanes each) per cycle: 8 fp32 MAC/cycle.
CORES = (
    Core(
        "Raspberry Pi 4 (Cortex-A72, 1.5 GHz)",
        1.5,
        8,
        "Arm Cortex-A72 Software Optimization Guide: FP/ASIMD pipes F0 and F1, FMLA (Q form) 2 per cycle",
    ),
    Core(
        "Jetson Orin Nano (Cortex-A78AE, 1.5 GHz)",
        1.5,
        8,
        "Arm Cortex-A78 Software Optimization Guide: ASIMD FMLA on V0 and V1, 2 per cycle; Orin Nano "
        "datasheet: 6-core A78AE at 1.5 GHz",
    ),
)
RATES = (15.0, 10.0)


def proc_status(pid: int, key: str) -> float:
    with open(f"/proc/{pid}/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith(key + ":")) / 1024


def cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime, stime


def network_macs(model: str, h: int, w: int) -> float | None:
    """First stage for an ``h`` x ``w`` frame plus the rescorer on its proposals; None without onnx."""
    try:
        from sonar_proposals.export.macs import count_macs
    except ImportError:
        return None
    from sonar_proposals.runtime.engine import Engine

    e = Engine(model, precision="fp32")
    wh, ww = e.working(np.zeros((h, w), np.uint8), e.default_config())[0].shape
    total = sum(count_macs(e.info.path, wh, ww).values())
    if e.second is not None and e.info.rescorer is not None:
        s, n = e.second.info.size, e.default_config().rescore
        total += n * sum(count_macs(e.info.rescorer, s, s).values())
    return float(total)


def measure(model: str, images: list, seconds: float, idle: float, status_period: float) -> dict:
    out: dict = {}
    t0 = time.monotonic()
    extra = ("--model", model, "--status-period", str(status_period), "--sonar", "bench")
    b = Bench(extra=extra)
    try:
        pid = b.daemon.pid
        b.send(images[0])
        wait_for(lambda: b.latencies, 60, "the first ProposalSet")
        out["start_s"] = time.monotonic() - t0
        time.sleep(idle)
        out["idle_mib"] = proc_status(pid, "VmRSS")
        for rate in RATES:
            n = max(1, int(rate * seconds))
            before_cpu, t = cpu_seconds(pid), time.monotonic()
            seqs, before, after = b.at_rate(images, n, rate)
            busy, wall = cpu_seconds(pid) - before_cpu, time.monotonic() - t
            out[rate] = {
                "cpu": busy / wall,
                "cpu_ms": busy * 1000 / max(1, after.processed - before.processed),
                "rss": proc_status(pid, "VmRSS"),
                "processed": after.processed - before.processed,
                "dropped": after.dropped - before.dropped,
                "sent": len(seqs),
                "p50_ms": after.latency_p50_ms,
            }
        out["hwm_mib"] = proc_status(pid, "VmHWM")
    finally:
        b.close()
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--model", action="append", default=[], help="bundled name or .onnx (default: fast, tiny)"
    )
    ap.add_argument("--seconds", type=float, default=20.0, help="seconds at each rate (default 20)")
    ap.add_argument("--size", default="320x480", help="synthetic frame WIDTHxHEIGHT (default 320x480)")
    ap.add_argument("--idle", type=float, default=2.0, help="seconds idle before VmRSS idle (default 2)")
    ap.add_argument("--status-period", type=float, default=1.0, help="the service's (default 1)")
    args = ap.parse_args(argv)
    models = args.model or ["fast", "tiny"]
    w, h = (int(v) for v in args.size.lower().split("x"))
    images = [synth_frame(s, synth_config(w, h)).image for s in range(16)]
    cpu = read_cpuinfo()
    here_peak = cpu.peak_macs()
    print(
        f"frames {w}x{h} uint8, {args.seconds:g} s at each of {', '.join(f'{r:g}' for r in RATES)} Hz; this "
        f"machine: {cpu.model or '?'}, {os.cpu_count()} CPUs shared with other jobs (load "
        f"{os.getloadavg()[0]:.2f}): absolute times are pessimistic"
    )
    for model in models:
        r = measure(model, images, args.seconds, args.idle, args.status_period)
        print(
            f"\n{model}: start to first ProposalSet {r['start_s']:.2f} s; VmRSS idle {r['idle_mib']:.1f} MiB"
        )
        for rate in RATES:
            m = r[rate]
            print(
                f"  {rate:4g} Hz: {m['cpu']:6.1%} of one core, VmRSS {m['rss']:6.1f} MiB; {m['processed']} of "
                f"{m['sent']} processed, {m['dropped']} dropped; latency p50 {m['p50_ms']:.1f} ms"
            )
        print(f"  VmHWM {r['hwm_mib']:.1f} MiB")
        macs = network_macs(model, h, w)
        per_frame_here = r[RATES[-1]]["cpu_ms"]  # CPU time a frame at 10 Hz: not inflated by other jobs
        if macs is None:
            print(
                "  on paper: MACs not counted (export/macs.py needs onnx: pip install -e . -e './tools[train]')"
            )
            continue
        peak_txt = f"{here_peak / 1e9:.1f} GMAC/s" if here_peak else "unknown"
        print(
            f"  on paper: {macs / 1e9:.3f} GMAC a frame (first stage + rescorer); here {per_frame_here:.1f} ms "
            f"of CPU a frame (at 10 Hz, all of the service's work), this core's peak {peak_txt} ({cpu.simd}: {FP32_MACS_PER_CYCLE[cpu.simd]} MAC/cycle x "
            f"cpu MHz)"
        )
        for core in CORES:
            floor = macs / core.peak * 1000
            scaled = per_frame_here * here_peak / core.peak if here_peak else float("nan")
            fits = "fits" if scaled < 1000 / 15 else "does not fit"
            print(
                f"    {core.name}: peak {core.peak / 1e9:.0f} GMAC/s -> floor {floor:.1f} ms, scaled from here "
                f"{scaled:.1f} ms a frame: 15 Hz (66.7 ms) {fits} on one core"
            )
    print("\ncore figures:", "; ".join(f"{c.name}: {c.macs_per_cycle} MAC/cycle ({c.source})" for c in CORES))


if __name__ == "__main__":
    main()
