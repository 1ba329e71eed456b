import torch

from mtlpose.data.transforms import PhotometricAugment


def test_value_p0_is_identity():
    img = torch.rand(3, 16, 16)
    aug = PhotometricAugment(
        p=0.0, brightness=0.2, contrast=0.2, blur_sigma=(0.5, 1.0), noise_std=(0.01, 0.02)
    )
    assert torch.equal(aug(img), img)


def test_value_p1_changes_and_stays_in_range():
    torch.manual_seed(0)
    img = torch.rand(3, 16, 16)
    aug = PhotometricAugment(
        p=1.0, brightness=0.2, contrast=0.2, blur_sigma=(0.5, 1.0), noise_std=(0.01, 0.02)
    )
    out = aug(img)
    assert out.shape == img.shape and not torch.equal(out, img)
    assert out.min() >= 0 and out.max() <= 1
