import pytest

from mtlpose.render import variant


def test_unknown_variant_is_refused():
    with pytest.raises(variant.VariantError, match="unknown variant 'llvm_rgb'"):
        variant.select_variant("llvm_rgb")


def test_auto_prefers_llvm_when_found():
    import mitsuba as mi

    name = variant.select_variant("auto")
    assert name == ("llvm_ad_rgb" if variant.find_llvm() else "scalar_rgb")
    assert mi.variant() == name


def test_explicit_cuda_without_gpu_fails_clearly():
    try:
        import torch

        has_gpu = torch.cuda.is_available()
    except ImportError:
        has_gpu = False
    if has_gpu:
        pytest.skip("a GPU is present")
    with pytest.raises(variant.VariantError, match="cuda_ad_rgb"):
        variant.select_variant("cuda")
    variant.select_variant("auto")


def test_find_llvm_respects_environment(monkeypatch, tmp_path):
    lib = tmp_path / "libLLVM.so.19.1"
    lib.write_bytes(b"")
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", str(lib))
    assert variant.find_llvm() == str(lib)
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", str(tmp_path / "missing.so"))
    assert variant.find_llvm() is None
