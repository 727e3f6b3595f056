"""Feature extractors: the FID Inception's layout and weights handling, random-conv, pixels."""

from __future__ import annotations

import socket
import urllib.request

import pytest
import torch

from anerf.eval.features import (
    FEATURE_SPACES,
    INCEPTION_WEIGHTS_ENV,
    INCEPTION_WEIGHTS_FILE,
    INCEPTION_WEIGHTS_URL,
    InceptionFeatures,
    InceptionWeightsError,
    PixelFeatures,
    RandomConvFeatures,
    make_feature_extractor,
)

# torchvision documents 27,161,264 parameters for inception_v3 (1000 classes, with AuxLogits).
# AuxLogits: conv0 768*128 + bn 2*128, conv1 128*768*5*5 + bn 2*768, fc 768*1000 + 1000.
_AUX = 768 * 128 + 2 * 128 + 128 * 768 * 25 + 2 * 768 + 768 * 1000 + 1000
# the FID graph: no AuxLogits, 1008 classes (8 more rows of fc, weight + bias)
FID_INCEPTION_PARAMS = 27_161_264 - _AUX + 8 * (2048 + 1)

# (key, shape) of pytorch-fid's pt_inception-2015-12-05-6726825d.pth, a sample across the blocks
KNOWN_KEYS = {
    "Conv2d_1a_3x3.conv.weight": (32, 3, 3, 3),
    "Conv2d_1a_3x3.bn.running_var": (32,),
    "Conv2d_2a_3x3.conv.weight": (32, 32, 3, 3),
    "Conv2d_2b_3x3.conv.weight": (64, 32, 3, 3),
    "Conv2d_3b_1x1.conv.weight": (80, 64, 1, 1),
    "Conv2d_4a_3x3.conv.weight": (192, 80, 3, 3),
    "Mixed_5b.branch1x1.conv.weight": (64, 192, 1, 1),
    "Mixed_5b.branch5x5_2.conv.weight": (64, 48, 5, 5),
    "Mixed_5b.branch_pool.conv.weight": (32, 192, 1, 1),
    "Mixed_5c.branch_pool.conv.weight": (64, 256, 1, 1),
    "Mixed_5d.branch3x3dbl_3.bn.weight": (96,),
    "Mixed_6a.branch3x3.conv.weight": (384, 288, 3, 3),
    "Mixed_6a.branch3x3dbl_3.conv.weight": (96, 96, 3, 3),
    "Mixed_6b.branch7x7_2.conv.weight": (128, 128, 1, 7),
    "Mixed_6b.branch7x7dbl_2.conv.weight": (128, 128, 7, 1),
    "Mixed_6c.branch7x7_1.conv.weight": (160, 768, 1, 1),
    "Mixed_6e.branch7x7dbl_5.conv.weight": (192, 192, 1, 7),
    "Mixed_6e.branch_pool.conv.weight": (192, 768, 1, 1),
    "Mixed_7a.branch3x3_2.conv.weight": (320, 192, 3, 3),
    "Mixed_7a.branch7x7x3_4.conv.weight": (192, 192, 3, 3),
    "Mixed_7b.branch1x1.conv.weight": (320, 1280, 1, 1),
    "Mixed_7b.branch3x3_2a.conv.weight": (384, 384, 1, 3),
    "Mixed_7b.branch3x3dbl_1.conv.weight": (448, 1280, 1, 1),
    "Mixed_7c.branch3x3dbl_3b.conv.weight": (384, 384, 3, 1),
    "Mixed_7c.branch_pool.conv.weight": (192, 2048, 1, 1),
    "Mixed_7c.branch_pool.bn.running_mean": (192,),
    "fc.weight": (1008, 2048),
    "fc.bias": (1008,),
}


@pytest.fixture(scope="module")
def inception() -> InceptionFeatures:
    torch.manual_seed(0)
    return InceptionFeatures()


@pytest.fixture
def no_network(monkeypatch):
    """Fail the test on any attempt to open a connection."""

    def refuse(*args, **kwargs):
        raise AssertionError("network access attempted")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)
    monkeypatch.setattr(urllib.request, "urlopen", refuse)
    monkeypatch.setattr(torch.hub, "load_state_dict_from_url", refuse)
    monkeypatch.setattr(torch.hub, "download_url_to_file", refuse)


# ---------------------------------------------------------------------------------------------
# inception
# ---------------------------------------------------------------------------------------------
def test_inception_without_weights_explains_and_never_downloads(monkeypatch, no_network):
    monkeypatch.delenv(INCEPTION_WEIGHTS_ENV, raising=False)
    with pytest.raises(InceptionWeightsError) as info:
        make_feature_extractor("inception")
    msg = str(info.value)
    for needle in (INCEPTION_WEIGHTS_FILE, INCEPTION_WEIGHTS_URL, "--inception-weights", INCEPTION_WEIGHTS_ENV,
                   "random-conv"):
        assert needle in msg
    assert INCEPTION_WEIGHTS_URL == ("https://github.com/mseitzer/pytorch-fid/releases/download/fid_weights/"
                                     "pt_inception-2015-12-05-6726825d.pth")
    assert isinstance(info.value, ValueError)
    # a path that does not exist: the same instructions, naming the path
    with pytest.raises(InceptionWeightsError, match="nowhere.pth does not exist.*" + INCEPTION_WEIGHTS_FILE):
        make_feature_extractor("inception", weights="/nonexistent/nowhere.pth")
    monkeypatch.setenv(INCEPTION_WEIGHTS_ENV, "/nonexistent/from_env.pth")
    with pytest.raises(InceptionWeightsError, match="from_env.pth does not exist"):
        make_feature_extractor("inception")


def test_inception_state_dict_layout(inception):
    sd = inception.state_dict()
    for key, shape in KNOWN_KEYS.items():
        assert key in sd, key
        assert tuple(sd[key].shape) == shape, key
    n_params = sum(p.numel() for p in inception.parameters())
    assert n_params == FID_INCEPTION_PARAMS == 23_850_960
    # 94 conv+bn blocks (5 stem, 3 x 7 in A, 4 in B, 4 x 10 in C, 6 in D, 2 x 9 in E) of 6 entries, + fc
    assert len(sd) == 94 * 6 + 2
    assert not any(k.startswith("AuxLogits") for k in sd)
    assert all(m.eps == 1e-3 for m in inception.modules() if isinstance(m, torch.nn.BatchNorm2d))
    assert not any(p.requires_grad for p in inception.parameters())


def test_inception_forward_shape_and_fid_quirks(inception):
    # (each forward costs ~6 GFLOP per image at 299 x 299: keep them few; batching is the base
    # class's, tested on random-conv)
    x = torch.rand(2, 3, 37, 50, generator=torch.Generator().manual_seed(0))
    f = inception(x)
    assert f.shape == (2, 2048) and f.dtype == torch.float32 and torch.isfinite(f).all()
    # the FID graph's pooling: Mixed_7c max-pools, the others average without counting padding
    assert inception.Mixed_7c.max_pool and not inception.Mixed_7b.max_pool
    assert inception.train().training is False  # batch norm stays in eval mode


def test_inception_blocks_pooling_and_branch_order(inception):
    """The FID graph's pool branches (last channels of each block's output, after the 1x1, 5x5 or
    3x3, and double-3x3 branches, as pytorch-fid concatenates them)."""
    import torch.nn.functional as F

    g = torch.Generator().manual_seed(3)
    # TF-style average pool: a constant map stays constant up to the border (padding not counted)
    from anerf.eval.features import avg_pool_no_pad

    torch.testing.assert_close(avg_pool_no_pad(torch.ones(1, 2, 5, 6)), torch.ones(1, 2, 5, 6))
    x = torch.rand(1, 288, 9, 9, generator=g)
    blk = inception.Mixed_5d
    out = blk(x)
    assert out.shape == (1, 64 + 64 + 96 + 64, 9, 9)
    ref = blk.branch_pool(F.avg_pool2d(x, 3, stride=1, padding=1, count_include_pad=False))
    torch.testing.assert_close(out[:, -64:], ref)
    torch.testing.assert_close(out[:, :64], blk.branch1x1(x))
    x = torch.rand(1, 2048, 5, 5, generator=g)
    blk = inception.Mixed_7c
    out = blk(x)
    assert out.shape == (1, 2048, 5, 5)
    torch.testing.assert_close(out[:, -192:], blk.branch_pool(F.max_pool2d(x, 3, stride=1, padding=1)))
    x = torch.rand(1, 1280, 5, 5, generator=g)
    blk = inception.Mixed_7b
    torch.testing.assert_close(blk(x)[:, -192:], blk.branch_pool(
        F.avg_pool2d(x, 3, stride=1, padding=1, count_include_pad=False)))


def test_inception_weights_round_trip(tmp_path, inception, no_network):
    state = dict(inception.state_dict())
    # a recognisable value no initialisation produces: it can only come from the file
    state["Conv2d_1a_3x3.bn.running_mean"] = torch.arange(32, dtype=torch.float32)
    path = tmp_path / INCEPTION_WEIGHTS_FILE
    torch.save(state, path)
    loaded = make_feature_extractor("inception", weights=path)
    assert isinstance(loaded, InceptionFeatures) and loaded.dim == 2048
    for k, v in loaded.state_dict().items():
        assert torch.equal(v, state[k]), k
    # (equal weights give equal features: the forward pass is tested above, once, as it is slow)
    # wrapped ({"state_dict": ...}), DataParallel-prefixed and without num_batches_tracked: accepted
    wrapped = {"state_dict": {"module." + k: v for k, v in state.items() if not k.endswith("num_batches_tracked")}}
    torch.save(wrapped, tmp_path / "wrapped.pth")
    again = InceptionFeatures.from_weights(tmp_path / "wrapped.pth")
    assert torch.equal(again.Mixed_7c.branch_pool.conv.weight, state["Mixed_7c.branch_pool.conv.weight"])


def test_inception_mismatched_weights_are_named(tmp_path, inception):
    state = inception.state_dict()
    bad = {k: v for k, v in state.items() if not k.startswith("Mixed_7c")}
    bad["AuxLogits.fc.weight"] = torch.zeros(1008, 768)
    torch.save(bad, tmp_path / "bad.pth")
    with pytest.raises(InceptionWeightsError, match=r"bad.pth does not fit .*missing keys \(Mixed_7c\..*"
                                                    r"unexpected keys \(AuxLogits.fc.weight\)"):
        make_feature_extractor("inception", weights=tmp_path / "bad.pth")
    shaped = dict(state)
    shaped["fc.weight"] = torch.zeros(1000, 2048)
    shaped["fc.bias"] = torch.zeros(1000)
    torch.save(shaped, tmp_path / "tv.pth")
    with pytest.raises(InceptionWeightsError, match=r"tv.pth has 2 tensors of the wrong shape \(fc.bias: file \(1000,\)"):
        make_feature_extractor("inception", weights=tmp_path / "tv.pth")
    (tmp_path / "junk.pth").write_bytes(b"not a torch file")
    with pytest.raises(InceptionWeightsError, match="junk.pth is not a readable torch weights file"):
        make_feature_extractor("inception", weights=tmp_path / "junk.pth")
    torch.save([1, 2, 3], tmp_path / "list.pth")
    with pytest.raises(InceptionWeightsError, match="list.pth does not hold a state dict"):
        make_feature_extractor("inception", weights=tmp_path / "list.pth")


# ---------------------------------------------------------------------------------------------
# random-conv and pixels
# ---------------------------------------------------------------------------------------------
def test_random_conv_deterministic_and_size_independent():
    a = make_feature_extractor("random-conv")
    torch.manual_seed(123)  # the global RNG plays no part
    b = make_feature_extractor("random-conv", seed=0)
    for k, v in a.state_dict().items():
        assert torch.equal(v, b.state_dict()[k])
    other = make_feature_extractor("random-conv", seed=1)
    assert not torch.equal(a.weight0, other.weight0)
    g = torch.Generator().manual_seed(2)
    x = torch.rand(3, 3, 48, 40, generator=g)
    fa = a(x)
    assert fa.shape == (3, a.dim) and a.dim == 512 and a.name == "random-conv"
    torch.testing.assert_close(b(x), fa)
    assert a(torch.rand(2, 3, 128, 96, generator=g)).shape == (2, 512)
    assert a(torch.rand(1, 3, 7, 9, generator=g)).shape == (1, 512)
    # batched == one by one
    torch.testing.assert_close(a(x, batch_size=1), fa, rtol=1e-5, atol=1e-6)
    # features separate different images, and a constant image differs from a textured one
    assert (fa[0] - fa[1]).abs().max() > 1e-3
    assert (a(torch.full((1, 3, 64, 64), 0.5)) - a(x[:1])).abs().max() > 1e-3
    # uint8 is read as [0, 255]
    torch.testing.assert_close(a((x * 255).round().to(torch.uint8)), a((x * 255).round() / 255))


def test_pixels_exact_on_a_hand_made_image():
    ex = make_feature_extractor("pixels")
    assert (ex.name, ex.dim) == ("pixels", 768)
    # 32 x 32 image of 2 x 2 constant blocks: the 16 x 16 area average is the block value
    values = torch.arange(3 * 16 * 16, dtype=torch.float32).reshape(1, 3, 16, 16) / 768.0
    img = values.repeat_interleave(2, -1).repeat_interleave(2, -2)
    torch.testing.assert_close(ex(img), values.flatten(1), rtol=0, atol=1e-7)
    # a 2 x 2 block with values 0, 0.2, 0.4, 1 averages to 0.4 (box filter, not point sampling)
    small = PixelFeatures(size=1)
    blk = torch.tensor([[0.0, 0.2], [0.4, 1.0]]).expand(1, 3, 2, 2)
    torch.testing.assert_close(small(blk), torch.full((1, 3), 0.4), rtol=0, atol=1e-7)
    # channel-major flattening: feature k*256 + 16*i + j is channel k, row i, column j
    img2 = torch.zeros(1, 3, 16, 16)
    img2[0, 2, 5, 7] = 1.0
    assert ex(img2).argmax().item() == 2 * 256 + 16 * 5 + 7


def test_factory_and_input_errors():
    assert FEATURE_SPACES == ("inception", "random-conv", "pixels", "chairs")
    assert isinstance(make_feature_extractor("random_conv"), RandomConvFeatures)
    with pytest.raises(ValueError, match="unknown feature space 'vgg'"):
        make_feature_extractor("vgg")
    with pytest.raises(ValueError, match="bad options for feature space 'pixels'"):
        make_feature_extractor("pixels", seed=3)
    with pytest.raises(ValueError, match="weights are only used by the 'inception'"):
        make_feature_extractor("pixels", weights="x.pth")
    ex = make_feature_extractor("pixels")
    with pytest.raises(ValueError, match=r"images must be \(B, 3, H, W\) RGB, got shape \(2, 16, 16, 3\)"):
        ex(torch.rand(2, 16, 16, 3))
    with pytest.raises(ValueError, match="batch_size must be positive"):
        ex(torch.rand(2, 3, 16, 16), batch_size=-1)
    assert ex(torch.rand(0, 3, 16, 16)).shape == (0, 768)
