"""Native bfloat16 or none: without it --bf16 says so in one line and runs float32."""

from __future__ import annotations

import smplpix.hardware as hardware


def test_without_native_bf16_the_flag_falls_back_to_float32_with_one_notice(monkeypatch, capsys):
    monkeypatch.setattr(hardware, "cpu_flags", lambda: frozenset({"avx2", "fma"}))
    assert not hardware.native_bf16("cpu")
    assert hardware.use_bf16(True) is False
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not native on this CPU" in err[0] and "running float32" in err[0]
    assert hardware.use_bf16(False) is False and capsys.readouterr().err == ""


def test_with_native_bf16_the_flag_is_kept_silently(monkeypatch, capsys):
    for flags in ({"avx512f", "avx512_bf16"}, {"amx_bf16", "amx_tile"}, {"asimd", "bf16"}):
        monkeypatch.setattr(hardware, "cpu_flags", lambda flags=flags: frozenset(flags))
        assert hardware.native_bf16("cpu") and hardware.use_bf16(True) is True
    assert capsys.readouterr().err == ""


def test_the_machine_record_names_the_cpu_and_the_flags_that_matter(monkeypatch):
    monkeypatch.setattr(hardware, "cpu_flags", lambda: frozenset({"avx2", "sse2", "avx512_bf16"}))
    info = hardware.machine_info()
    assert info["flags"] == ["avx2", "avx512_bf16"] and info["native_bf16"] is True and info["cpu"]


def test_the_forced_avx2_path_drops_avx512_and_bf16_and_builds_the_portable_kernel(monkeypatch):
    from scale_render.model import decoder_kernel

    monkeypatch.setenv("SCALE_RENDER_CPU", "avx2")
    hardware.cpu_flags.cache_clear()
    try:
        flags = hardware.cpu_flags()
        assert not any(f.startswith(("avx512", "amx")) for f in flags)
        assert not hardware.native_bf16("cpu") and hardware.machine_info()["forced_avx2"] is True
        built = {}
        monkeypatch.setattr(decoder_kernel, "build_kernel", lambda folder, flags=(): built.setdefault("flags", flags))
        decoder_kernel.load_kernel.cache_clear()
        decoder_kernel.load_kernel()
        assert built["flags"] == decoder_kernel.PORTABLE_FLAGS
    finally:
        hardware.cpu_flags.cache_clear()
        decoder_kernel.load_kernel.cache_clear()
