import timm
import torch

from mtlpose.model.backbone import Backbone


def test_value_taps_match_timms_feature_info():
    """The four taps are timm's stride-4..32 features: channels as timm reports them, maps of
    size input / stride."""
    bb = Backbone("test_efficientnet")
    info = timm.create_model("test_efficientnet", features_only=True).feature_info
    by_stride = dict(zip(info.reduction(), info.channels(), strict=True))
    feats = bb(torch.rand(1, 3, 64, 96))
    assert bb.strides == [4, 8, 16, 32]
    assert [f.shape[1] for f in feats] == [by_stride[s] for s in bb.strides] == bb.channels
    assert [tuple(f.shape[2:]) for f in feats] == [(64 // s, 96 // s) for s in bb.strides]


def test_pretrained_from_local_checkpoint(tmp_path):
    src = Backbone("test_efficientnet")
    with torch.no_grad():
        for p in src.parameters():
            p.add_(0.5)
    path = tmp_path / "w.pt"
    torch.save(src.body.state_dict(), path)
    dst = Backbone("test_efficientnet", pretrained=str(path))
    for a, b in zip(src.parameters(), dst.parameters(), strict=True):
        assert torch.equal(a, b)
