"""Pretrained weights: the offline Lite0 package mapped onto timm, strict loading, clear errors."""

import pytest
import timm
import torch

from mtlpose.model import weights
from mtlpose.model.backbone import Backbone
from mtlpose.model.weights import OFFLINE, PretrainedWeightsError


@pytest.fixture(scope="module")
def lite0_state():
    return torch.load(OFFLINE["lite0"].path(), map_location="cpu", weights_only=True)


@pytest.fixture(scope="module")
def lite0():
    return Backbone("tf_efficientnet_lite0", pretrained="lite0")


def test_lite0_tensors_land_where_their_role_says(lite0, lite0_state):
    body, sd = lite0.body, lite0_state
    # stem, the first (depthwise-separable) block, an inverted residual mid-network, the last block
    pairs = {
        "_conv_stem.weight": body.conv_stem.weight,
        "_bn0.running_var": body.bn1.running_var,
        "_blocks.0._depthwise_conv.weight": body.blocks[0][0].conv_dw.weight,
        "_blocks.0._project_conv.weight": body.blocks[0][0].conv_pw.weight,
        "_blocks.0._bn2.running_mean": body.blocks[0][0].bn2.running_mean,
        "_blocks.6._expand_conv.weight": body.blocks[3][1].conv_pw.weight,  # stages of 1,2,2,3,3,4,1
        "_blocks.6._bn1.weight": body.blocks[3][1].bn2.weight,
        "_blocks.15._project_conv.weight": body.blocks[6][0].conv_pwl.weight,
        "_blocks.15._bn2.bias": body.blocks[6][0].bn3.bias,
    }
    for key, tensor in pairs.items():
        assert torch.equal(tensor, sd[key]), key
    assert lite0.weights.startswith("lite0") and "Apache-2.0" in lite0.weights


def test_lite0_every_backbone_tensor_comes_from_the_file(lite0, lite0_state):
    values = {tuple(v.flatten()[:8].tolist()) + (v.numel(),) for v in lite0_state.values() if v.dim()}
    for name, p in lite0.body.state_dict().items():
        if p.dim():
            assert tuple(p.flatten()[:8].tolist()) + (p.numel(),) in values, name


def test_lite0_expects_tf_input_statistics(lite0):
    assert lite0.mean == (0.5, 0.5, 0.5) and lite0.std == (0.5, 0.5, 0.5)
    assert Backbone("test_efficientnet").mean == pytest.approx((0.485, 0.456, 0.406))


def test_lite0_on_another_architecture_is_refused():
    with pytest.raises(PretrainedWeightsError, match="tf_efficientnet_lite0, not efficientnet_b0"):
        Backbone("efficientnet_b0", pretrained="lite0")


def test_checkpoint_missing_a_tensor_names_it(tmp_path):
    state = Backbone("test_efficientnet").body.state_dict()
    first = next(iter(state))
    del state[first]
    torch.save(state, tmp_path / "w.pt")
    with pytest.raises(PretrainedWeightsError, match=f"lacks 1 of .* the first '{first}'"):
        Backbone("test_efficientnet", pretrained=str(tmp_path / "w.pt"))


def test_checkpoint_of_another_shape_names_key_and_both_shapes(tmp_path):
    state = Backbone("test_efficientnet").body.state_dict()
    state["conv_stem.weight"] = torch.zeros(3, 3, 3, 3)
    torch.save(state, tmp_path / "w.pt")
    own = tuple(Backbone("test_efficientnet").body.conv_stem.weight.shape)
    with pytest.raises(PretrainedWeightsError, match=rf"'conv_stem.weight' has shape \(3, 3, 3, 3\).*{own}"):
        Backbone("test_efficientnet", pretrained=str(tmp_path / "w.pt"))


def test_missing_checkpoint_file_and_unknown_source_are_errors(tmp_path):
    with pytest.raises(PretrainedWeightsError, match="no checkpoint file"):
        Backbone("test_efficientnet", pretrained=str(tmp_path / "none.pt"))
    with pytest.raises(PretrainedWeightsError, match="lite0"):
        weights.resolve("imagenet")


def test_hub_without_network_names_the_offline_option(monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    import huggingface_hub.constants as c

    monkeypatch.setattr(c, "HF_HUB_OFFLINE", True)
    with pytest.raises(PretrainedWeightsError, match="pretrained=<offline source>: lite0"):
        Backbone("test_efficientnet", pretrained="hub")


def test_renaming_rejects_keys_of_another_layout():
    full = timm.create_model("tf_efficientnet_lite0")
    with pytest.raises(PretrainedWeightsError, match="unknown weights key 'features.0.weight'"):
        weights._lukemelas_to_timm({"features.0.weight": torch.zeros(1)}, full)


def test_freeze_fixes_leading_stages_and_their_statistics():
    bb = Backbone("test_efficientnet", freeze=2)
    frozen = [bb.body.conv_stem, bb.body.bn1, bb.body.blocks[0]]
    assert all(not p.requires_grad for m in frozen for p in m.parameters())
    assert all(p.requires_grad for p in bb.body.blocks[1].parameters())
    bb.train()
    assert not bb.body.bn1.training and bb.body.blocks[1][0].bn1.training
    before = bb.body.bn1.running_mean.clone()
    bb(torch.rand(2, 3, 64, 64))
    assert torch.equal(bb.body.bn1.running_mean, before)
    stages = 1 + len(bb.body.blocks)
    with pytest.raises(ValueError, match=f"has {stages} stages"):
        Backbone("test_efficientnet", freeze=stages + 1)
