"""What the CPU can do: SIMD width, FMA units, integer dot products (from /proc/cpuinfo), and the peak
multiply-accumulate rate of one core that follows from them.

The peak is a model, not a measurement: ``lanes x FMA units x clock``, with the unit counts stated in
:data:`FP32_MACS_PER_CYCLE` / :data:`INT8_MACS_PER_CYCLE` (two FMA ports, as on Xeon Gold/Platinum and
most client cores since Haswell; one-port parts reach half). benchmarks/speed.py prints it with its
assumptions; the engine (runtime/loader.py) asks :func:`has_int8_dot` before it picks an int8 variant.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

CPUINFO = Path("/proc/cpuinfo")

# fp32 MACs per cycle per core: (SIMD level, lanes x FMA ports)
FP32_MACS_PER_CYCLE = {"avx512f": 16 * 2, "avx2+fma": 8 * 2, "asimd": 4 * 2, "sse": 4}
# int8 MACs per cycle per core with a dot-product instruction (vpdpbusd 512/256 bit, ARM sdot)
INT8_MACS_PER_CYCLE = {"avx512_vnni": 64 * 2, "avx_vnni": 32 * 2, "asimddp": 16 * 2}


@dataclass(frozen=True)
class CpuInfo:
    model: str
    flags: frozenset[str]
    mhz: float | None  # the "cpu MHz" line (the current clock, not a guaranteed one), if any

    @property
    def simd(self) -> str:
        """The widest fp32 FMA level: ``avx512f``, ``avx2+fma``, ``asimd`` (ARM NEON) or ``sse``."""
        f = self.flags
        if "avx512f" in f:
            return "avx512f"
        if "avx2" in f and "fma" in f:
            return "avx2+fma"
        if "asimd" in f:
            return "asimd"
        return "sse"

    @property
    def int8_dot(self) -> str | None:
        """The integer dot-product extension (``avx512_vnni``, ``avx_vnni``, ``asimddp``), or None."""
        for name in INT8_MACS_PER_CYCLE:
            if name in self.flags:
                return name
        return None

    def peak_macs(self, ghz: float | None = None, int8: bool = False) -> float | None:
        """Peak MAC/s of one core at ``ghz`` (default: the "cpu MHz" line); None if neither is known
        or, with ``int8``, when the CPU has no dot-product instruction."""
        clock = ghz if ghz is not None else (None if self.mhz is None else self.mhz / 1000)
        if clock is None:
            return None
        if int8:
            dot = self.int8_dot
            return None if dot is None else INT8_MACS_PER_CYCLE[dot] * clock * 1e9
        return FP32_MACS_PER_CYCLE[self.simd] * clock * 1e9


def parse_cpuinfo(text: str) -> CpuInfo:
    """The first processor block of /proc/cpuinfo text (``flags`` on x86, ``Features`` on ARM)."""
    model, mhz = "", None
    flags: frozenset[str] = frozenset()
    for line in text.splitlines():
        if not line.strip():
            if flags:
                break  # end of the first block that had flags
            continue
        key, _, value = (s.strip() for s in line.partition(":"))
        if key in ("flags", "Features") and not flags:
            flags = frozenset(value.split())
        elif key in ("model name", "Processor", "CPU part") and not model:
            model = value
        elif key == "cpu MHz" and mhz is None:
            try:
                mhz = float(value)
            except ValueError:
                mhz = None
    return CpuInfo(model, flags, mhz)


def read_cpuinfo(path: Path = CPUINFO) -> CpuInfo:
    """This machine's CPU (an empty CpuInfo where /proc/cpuinfo cannot be read)."""
    try:
        return parse_cpuinfo(path.read_text())
    except OSError:
        return CpuInfo("", frozenset(), None)


def has_int8_dot(info: CpuInfo | None = None) -> bool:
    """Whether this CPU has integer dot-product instructions (VNNI or ARM dot product)."""
    return (info or read_cpuinfo()).int8_dot is not None
