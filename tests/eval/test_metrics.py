"""PSNR and SSIM against closed forms and scikit-image."""

from __future__ import annotations

import pytest
import torch
from skimage.metrics import structural_similarity

from anerf.eval.metrics import psnr, ssim


def test_psnr_closed_form():
    a = torch.zeros(2, 8, 8, 3)
    b = a + 0.1
    torch.testing.assert_close(psnr(a, b), torch.full((2,), 20.0, dtype=torch.float64))
    assert torch.isinf(psnr(a, a)).all()


@pytest.mark.parametrize("seed", [0, 1])
def test_ssim_matches_skimage(seed):
    g = torch.Generator().manual_seed(seed)
    a = torch.rand(2, 40, 33, 3, generator=g)
    b = (a + 0.1 * torch.randn(2, 40, 33, 3, generator=g)).clamp(0, 1)
    ours = ssim(a, b)
    for k in range(2):
        ref = structural_similarity(a[k].numpy(), b[k].numpy(), channel_axis=-1, data_range=1.0,
                                    gaussian_weights=True, sigma=1.5, use_sample_covariance=False)
        assert ours[k].item() == pytest.approx(ref, abs=1e-6)
    assert ssim(a, a).sub(1).abs().max() < 1e-12
    with pytest.raises(ValueError, match="smaller than the SSIM window"):
        ssim(a[:, :5, :5], b[:, :5, :5])
