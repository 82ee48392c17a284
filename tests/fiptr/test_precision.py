"""train.amp "auto": bf16 only where the CPU multiplies bf16 natively (or a CUDA device supports it)."""

import pytest

from fiptr import precision


def test_cpu_flags_are_read_from_cpuinfo(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nflags\t\t: fpu sse avx512f amx_bf16 amx_tile\nbogomips\t: 4000\n")
    assert precision.cpu_flags(info) == {"fpu", "sse", "avx512f", "amx_bf16", "amx_tile"}
    assert precision.cpu_flags(tmp_path / "absent") == set()


@pytest.mark.parametrize(
    ("flags", "expected"),
    [({"avx512f", "amx_bf16"}, True), ({"avx512f", "avx512_bf16"}, True), ({"avx512f", "avx2"}, False), (set(), False)],
)
def test_auto_is_bf16_exactly_where_the_cpu_has_native_bf16(monkeypatch, flags, expected):
    monkeypatch.setattr(precision, "cpu_flags", lambda: flags)
    assert precision.uses_bf16("auto", "cpu") is expected
    assert precision.uses_bf16("bf16", "cpu") is True and precision.uses_bf16("none", "cpu") is False


def test_an_unknown_amp_is_refused():
    with pytest.raises(ValueError, match="train.amp must be one of none, bf16, auto, got 'fp8'"):
        precision.uses_bf16("fp8", "cpu")
