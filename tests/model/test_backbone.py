import torch

from mtlpose.model.backbone import Backbone


def test_smoke_channels_strides_measured():
    bb = Backbone("test_efficientnet")
    feats = bb(torch.rand(1, 3, 64, 64))
    assert [f.shape[1] for f in feats] == bb.channels
    assert bb.strides == [4, 8, 16, 32]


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
