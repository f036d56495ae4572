"""Mitsuba variant selection (issue 15 item 4): the decision is tested with injected variant lists
and fake probes, so the GPU branch is covered on machines without a GPU."""

from __future__ import annotations

import pytest

from dtofsim.renderers.variant import (
    CUDA_VARIANT,
    LLVM_VARIANT,
    SCALAR_VARIANT,
    cuda_libraries_present,
    select_variant,
)

ALL = ["scalar_rgb", "scalar_spectral", "llvm_ad_rgb", "cuda_ad_rgb", "cuda_rgb"]
CPU_ONLY = ["scalar_rgb", "llvm_ad_rgb"]


class Probe:
    """A fake probe that records whether it was asked."""

    def __init__(self, answer: bool) -> None:
        self.answer, self.calls = answer, 0

    def __call__(self) -> bool:
        self.calls += 1
        return self.answer


def test_gpu_is_preferred_where_cuda_and_optix_render() -> None:
    cuda, llvm = Probe(True), Probe(True)
    variant, why = select_variant(ALL, cuda_ok=cuda, llvm_ok=llvm)
    assert variant == CUDA_VARIANT and "CUDA" in why
    assert (cuda.calls, llvm.calls) == (1, 0)  # the CPU probe is not run once the GPU answers


def test_cpu_paths_stay_the_default_without_a_gpu() -> None:
    cuda, llvm = Probe(False), Probe(True)
    assert select_variant(ALL, cuda_ok=cuda, llvm_ok=llvm)[0] == LLVM_VARIANT
    assert cuda.calls == 1
    # a Mitsuba build without CUDA variants never runs the CUDA probe
    cuda = Probe(True)
    assert select_variant(CPU_ONLY, cuda_ok=cuda, llvm_ok=llvm)[0] == LLVM_VARIANT
    assert cuda.calls == 0
    assert select_variant(ALL, cuda_ok=Probe(False), llvm_ok=Probe(False))[0] == SCALAR_VARIANT


def test_forced_variant_is_checked_and_never_falls_back() -> None:
    assert select_variant(ALL, forced="scalar_rgb", cuda_ok=Probe(True), llvm_ok=Probe(True)) == (
        "scalar_rgb", "forced by DTOFSIM_MITSUBA_VARIANT")
    assert select_variant(ALL, forced="cuda_rgb", cuda_ok=Probe(True))[0] == "cuda_rgb"
    with pytest.raises(RuntimeError, match="CUDA/OptiX probe failed"):
        select_variant(ALL, forced="cuda_ad_rgb", cuda_ok=Probe(False), llvm_ok=Probe(True))
    with pytest.raises(RuntimeError, match="LLVM probe failed"):
        select_variant(ALL, forced="llvm_ad_rgb", llvm_ok=Probe(False))
    with pytest.raises(ValueError, match="DTOFSIM_MITSUBA_VARIANT='cuda_ad_spectral'.*not a compiled"):
        select_variant(ALL, forced="cuda_ad_spectral")


def test_missing_driver_libraries_answer_without_a_probe() -> None:
    assert cuda_libraries_present(("libdtofsim-no-such-library.so.1",)) is False
    assert cuda_libraries_present(()) is True


def test_this_machine_picks_a_compiled_variant() -> None:
    mi = pytest.importorskip("mitsuba")
    from dtofsim.renderers.variant import choose_variant, cuda_libraries_present, cuda_usable

    chosen = choose_variant()
    assert chosen in mi.variants()
    if not cuda_libraries_present():  # no GPU here: a CPU variant, and no CUDA child was started
        assert not chosen.startswith("cuda_") and cuda_usable() is False


def test_probe_answer_is_cached_on_disk(tmp_path, monkeypatch) -> None:
    """A second process reuses a successful probe instead of starting a child Python again;
    the key changes with the libraries Dr.Jit could load."""
    pytest.importorskip("mitsuba")
    import subprocess

    from dtofsim.renderers import variant as v

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv("DTOFSIM_LLVM_USABLE", raising=False)
    calls: list[list[str]] = []

    class Done:
        returncode, stdout, stderr = 0, "ok\n", ""

    def fake_run(cmd, **kw):
        calls.append(cmd)
        return Done()

    monkeypatch.setattr(subprocess, "run", fake_run)
    assert v._probe("llvm_ad_rgb", "DTOFSIM_LLVM_USABLE", 1.0) is True
    assert len(calls) == 1 and calls[0][-1] == "llvm_ad_rgb"
    monkeypatch.delenv("DTOFSIM_LLVM_USABLE")  # a fresh process: no environment cache
    assert v._probe("llvm_ad_rgb", "DTOFSIM_LLVM_USABLE", 1.0) is True
    assert len(calls) == 1  # answered from the disk cache
    lib = tmp_path / "libLLVM.so.99"
    lib.write_bytes(b"x")
    monkeypatch.setenv("LD_LIBRARY_PATH", str(tmp_path))
    monkeypatch.delenv("DTOFSIM_LLVM_USABLE")
    assert v._probe("llvm_ad_rgb", "DTOFSIM_LLVM_USABLE", 1.0) is True
    assert len(calls) == 2  # another LLVM could be loaded now: probed again
    Done.returncode = 1  # a failure (a timeout on a loaded machine, say) is not stored
    (tmp_path / "libLLVM.so.98").write_bytes(b"y")
    for _ in range(2):
        monkeypatch.delenv("DTOFSIM_LLVM_USABLE")
        assert v._probe("llvm_ad_rgb", "DTOFSIM_LLVM_USABLE", 1.0) is False
    assert len(calls) == 4
