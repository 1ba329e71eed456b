import pytest

from mtlpose.render import variant


def test_unknown_variant_is_refused():
    with pytest.raises(variant.VariantError, match="unknown variant 'llvm_rgb'"):
        variant.select_variant("llvm_rgb")


@pytest.fixture
def restore_variant():
    yield
    variant.select_variant("auto")


def test_auto_without_llvm_renders_on_scalar_and_says_how_to_fix(monkeypatch, caplog, restore_variant):
    import mitsuba as mi

    monkeypatch.setattr(variant, "find_llvm", lambda: None)
    monkeypatch.setattr(variant, "_warned", False)
    with caplog.at_level("WARNING", logger=variant.log.name):
        assert variant.select_variant("auto") == "scalar_rgb"
    assert mi.variant() == "scalar_rgb"
    assert "render/install_llvm.sh" in caplog.text
    assert _renders_white()


def test_auto_with_llvm_found_really_runs_on_llvm(restore_variant):
    """Where a libLLVM is found, ``auto`` must start the JIT variant and a scene must render on it."""
    import mitsuba as mi

    if variant.find_llvm() is None:
        pytest.skip("no libLLVM on this machine (make install provides one)")
    assert variant.select_variant("auto") == "llvm_ad_rgb"
    assert mi.variant() == "llvm_ad_rgb"
    assert _renders_white()


def _renders_white() -> bool:
    """A 4 x 4 view of a constant white environment renders as 1 in the current variant."""
    import mitsuba as mi
    import numpy as np

    scene = mi.load_dict(
        {
            "type": "scene",
            "integrator": {"type": "path"},
            "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 4, "height": 4}},
            "emitter": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
        }
    )
    return bool(np.allclose(np.asarray(mi.render(scene, spp=4)), 1.0, atol=1e-3))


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
