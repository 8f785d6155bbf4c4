import pytest
from sonar_proposals.runtime.cpu import CpuInfo, has_int8_dot, parse_cpuinfo, read_cpuinfo

XEON = """processor\t: 0
vendor_id\t: GenuineIntel
model name\t: Intel(R) Xeon(R) CPU @ 2.00GHz
cpu MHz\t\t: 2000.000
flags\t\t: fpu sse sse2 avx avx2 fma avx512f avx512bw

processor\t: 1
model name\t: Other
cpu MHz\t\t: 1200.000
flags\t\t: fpu avx512_vnni
"""

ARM = """processor\t: 0
BogoMIPS\t: 50.00
Features\t: fp asimd evtstrm aes crc32 asimddp
CPU part\t: 0xd0c
"""


def test_xeon_without_vnni_first_block_only():
    c = parse_cpuinfo(XEON)
    assert c.model == "Intel(R) Xeon(R) CPU @ 2.00GHz" and c.mhz == 2000.0
    assert c.simd == "avx512f" and c.int8_dot is None and not has_int8_dot(c)
    # 16 fp32 lanes x 2 FMA ports x 2.0 GHz = 64 GMAC/s
    assert c.peak_macs() == pytest.approx(64e9)
    assert c.peak_macs(ghz=3.0) == pytest.approx(96e9)
    assert c.peak_macs(int8=True) is None


def test_arm_dot_product_and_levels():
    c = parse_cpuinfo(ARM)
    assert c.simd == "asimd" and c.int8_dot == "asimddp" and c.mhz is None
    assert c.peak_macs() is None  # no clock known
    assert c.peak_macs(ghz=2.0) == pytest.approx(4 * 2 * 2e9)
    assert c.peak_macs(ghz=2.0, int8=True) == pytest.approx(16 * 2 * 2e9)
    vnni = CpuInfo("x", frozenset({"avx2", "fma", "avx_vnni"}), 1000.0)
    assert vnni.simd == "avx2+fma" and vnni.peak_macs(int8=True) == pytest.approx(64e9)
    assert CpuInfo("x", frozenset({"sse2"}), None).simd == "sse"


def test_this_machine_and_a_missing_file(tmp_path):
    assert read_cpuinfo(tmp_path / "none") == CpuInfo("", frozenset(), None)
    c = read_cpuinfo()
    assert isinstance(c.flags, frozenset)
