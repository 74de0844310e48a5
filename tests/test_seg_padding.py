"""DeepLabV3+ on inputs that are not a multiple of 16 (the reference's 513 x 513): the padding
must not change the kept output (issue 18 D2). Reference: numpy pads the input the same way
(reflect at the right and bottom; edge for tiny inputs), smp's own forward runs on it, and the
result is cropped back; the model's output must equal it exactly, so a pad on the wrong side, the
wrong mode or a shifted crop all fail."""
import numpy as np
import pytest


@pytest.fixture(scope="module")
def model():
    pytest.importorskip("torch")
    pytest.importorskip("segmentation_models_pytorch")
    from segmentation.model import build_model

    return build_model("mobilenet_v2", 2, log=lambda s: None).eval()


# 513 rows (the reference's size; 24 columns keep CPU time short), odd sizes, and a tiny input
@pytest.mark.parametrize("h,w,mode", [(513, 24, "reflect"), (49, 37, "reflect"), (9, 20, "edge")])
def test_padding_keeps_the_output_of_the_padded_image(model, h, w, mode):
    import segmentation_models_pytorch as smp
    import torch

    m = model
    g = torch.Generator().manual_seed(0)
    x = torch.rand(1, 3, h, w, generator=g)
    ph, pw = (-h) % 16, (-w) % 16
    assert ph or pw  # the padding branch is taken
    xp = np.pad(x.numpy(), ((0, 0), (0, 0), (0, ph), (0, pw)), mode=mode)
    with torch.no_grad():
        got = m(x)
        ref = smp.DeepLabV3Plus.forward(m, torch.from_numpy(xp))[..., :h, :w]
        assert got.shape == (1, 2, h, w)
        assert torch.equal(got, ref)
        # and padding on the other side (top/left) would not give it: the test can tell
        xo = np.pad(x.numpy(), ((0, 0), (0, 0), (ph, 0), (pw, 0)), mode=mode)
        other = smp.DeepLabV3Plus.forward(m, torch.from_numpy(xo))[..., ph:, pw:]
        assert not torch.equal(got, other)
