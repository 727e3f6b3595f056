"""The 'chairs' feature space (anerf.eval.chair_features) and its training (anerf.train.chair_features):
the weights file and its errors, chairs vs fog."""

from __future__ import annotations

import torch

import pytest

from anerf.data.meshes import ChairParams, sample_chair_params
from anerf.eval.chair_features import (
    CATEGORICAL_TARGETS,
    CHAIR_FEATURES_ENV,
    CONTINUOUS_TARGETS,
    ChairFeatures,
    ChairFeaturesWeightsError,
    ChairNet,
    chair_targets,
    load_chair_features,
)
from anerf.eval.features import FEATURE_SPACES, make_feature_extractor
from anerf.train.chair_features import (
    DEFAULT_FIRST_SEED,
    fit_chair_net,
    render_chair_views,
    save_chair_features,
    train_chair_features,
)

# a few seconds: 48 chairs x 4 views at 32 px, a small network on 32 px inputs
TINY = dict(chairs=48, views=4, res=32, epochs=10, workers=1, held_out=0.25, seed=0, batch_size=16, lr=3e-3,
            input_size=32, channels=(8, 16, 32, 32), feature_dim=32, show_progress=False)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    path = tmp_path_factory.mktemp("chair_features") / "tiny.pt"
    summary = train_chair_features(path, **TINY)
    return path, summary


@pytest.fixture(scope="module")
def probe_images() -> torch.Tensor:
    """16 renders (8 chairs x 2 views) of chairs neither trained on nor held out, ``(16, 3, 32, 32)``."""
    images, _, _ = render_chair_views(range(5000, 5008), 2, 32, show_progress=False)
    return images.flatten(0, 1).float() / 255.0


def test_tiny_training_reduces_the_loss_and_writes_a_loadable_file(tiny, probe_images):
    path, summary = tiny
    assert summary["final_loss"] < 0.9 * summary["initial_loss"]
    assert summary["epoch_losses"][-1] < summary["epoch_losses"][0]
    assert summary["held_out_chairs"] == 12 and summary["train_images"] == 36 * 4
    held = summary["held_out"]
    assert set(held["r2"]) == {c[0] for c in CONTINUOUS_TARGETS}
    assert set(held["accuracy"]) == {c[0] for c in CATEGORICAL_TARGETS}
    assert held["groups"]["style_accuracy"] is not None
    fx = make_feature_extractor("chairs", weights=path)
    assert isinstance(fx, ChairFeatures) and fx.name == "chairs" and fx.dim == 32 and fx.input_size == 32
    meta = fx.meta
    assert meta["version"] == 1 and meta["feature_dim"] == 32 and meta["channels"] == [8, 16, 32, 32]
    training = meta["training"]
    assert training["first_seed"] == DEFAULT_FIRST_SEED and training["chairs"] == 48 and training["seed"] == 0
    assert len(training["held_out_seeds"]) == 12
    assert all(DEFAULT_FIRST_SEED <= s < DEFAULT_FIRST_SEED + 48 for s in training["held_out_seeds"])
    assert [c["name"] for c in meta["continuous"]] == [c[0] for c in CONTINUOUS_TARGETS]
    assert all(c["std"] > 0 for c in meta["continuous"])
    # the network never trains, features are deterministic and the same after another load
    fx.train()
    assert not fx.training and not any(p.requires_grad for p in fx.parameters())
    again = load_chair_features(path)
    torch.testing.assert_close(fx(probe_images), again(probe_images), rtol=0, atol=0)
    guess = fx.predict(probe_images[:2])
    assert len(guess) == 2 and guess[0]["base_type"] in ("four_legs", "three_legs", "pedestal", "sled")
    assert isinstance(guess[0]["seat_height"], float)


def test_saved_file_loads_back_into_the_same_features(tmp_path, probe_images):
    images = (probe_images[:8] * 255).round().to(torch.uint8)
    params = [sample_chair_params(s) for s in range(5000, 5004) for _ in range(2)]
    fit = fit_chair_net(images, params, epochs=2, batch_size=4, input_size=32, channels=(8, 16), feature_dim=16,
                        show_progress=False)
    before = ChairFeatures(fit.net, fit.meta)
    path = save_chair_features(tmp_path / "sub" / "f.pt", fit.net, {**fit.meta, "training": {"note": "test"}})
    assert path.is_file() and not list(path.parent.glob(".*tmp"))  # atomic: no temporary left
    after = make_feature_extractor("chairs", weights=path)
    torch.testing.assert_close(after(probe_images), before(probe_images), rtol=0, atol=0)
    assert after.meta["training"] == {"note": "test"}


def test_feature_dimension_and_any_input_size():
    fx = ChairFeatures(ChairNet(), {"input_size": 64, "continuous": [], "categorical": []})
    assert fx.dim == 128
    assert 200_000 < sum(p.numel() for p in fx.parameters()) < 1_000_000
    for h, w in ((64, 64), (32, 32), (17, 23), (100, 80)):
        assert fx(torch.rand(3, 3, h, w)).shape == (3, 128)
    assert fx(torch.zeros(2, 3, 32, 32, dtype=torch.uint8)).shape == (2, 128)
    assert fx(torch.rand(0, 3, 32, 32)).shape == (0, 128)
    with pytest.raises(ValueError, match=r"\(B, 3, H, W\)"):
        fx(torch.rand(2, 32, 32, 3))


def test_chairs_are_far_from_grey_and_fog(tiny, probe_images):
    """A uniform grey image lies outside the cloud of chair features (farther from every chair than
    chairs are from their nearest neighbour); uniform fog and translucent chairs (what a failing
    GAN makes) sit, on average, farther from the chairs' mean feature than the median chair does."""
    fx = make_feature_extractor("chairs", weights=tiny[0])
    f = fx(probe_images)
    nearest = (torch.cdist(f, f) + torch.eye(len(f)) * 1e9).min(1).values.median()
    grey = fx(torch.full((1, 3, 32, 32), 0.5))
    assert torch.cdist(grey, f).min() > nearest
    centre = f.mean(0)
    spread = (f - centre).norm(dim=1).median()
    uniform_fog = (0.3 * probe_images.mean((2, 3), keepdim=True) + 0.7).expand_as(probe_images)
    translucent = 0.3 * probe_images + 0.7  # each chair at 30 % opacity over white
    for fog in (uniform_fog, translucent):
        assert (fx(fog).mean(0) - centre).norm() > spread


def test_wrong_or_missing_weights_name_the_file(tmp_path, monkeypatch):
    monkeypatch.delenv(CHAIR_FEATURES_ENV, raising=False)
    missing = tmp_path / "nowhere" / "chairs.pt"
    with pytest.raises(ChairFeaturesWeightsError, match=r"nowhere/chairs\.pt does not exist.*make-chair-features"):
        make_feature_extractor("chairs", weights=missing)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a torch file")
    with pytest.raises(ChairFeaturesWeightsError, match=r"junk\.pt is not a readable torch weights file"):
        load_chair_features(junk)
    plain = tmp_path / "plain.pt"
    torch.save(ChairNet((8, 16), 16).state_dict(), plain)
    with pytest.raises(ChairFeaturesWeightsError, match=r"plain\.pt is not a chair-features weights file"):
        make_feature_extractor("chairs", weights=plain)
    net = ChairNet((8, 16), 16)
    meta = {"input_size": 32, "continuous": [{"name": n, "group": g, "mean": 0.0, "std": 1.0}
                                             for n, g, _, _ in CONTINUOUS_TARGETS],
            "categorical": [{"name": n, "group": g, "classes": list(c)} for n, g, c, _, _ in CATEGORICAL_TARGETS]}
    good = save_chair_features(tmp_path / "good.pt", net, meta)
    obj = torch.load(good, weights_only=True)
    torch.save({**obj, "version": 99}, tmp_path / "future.pt")
    with pytest.raises(ChairFeaturesWeightsError, match=r"future\.pt is chair-features version 99"):
        load_chair_features(tmp_path / "future.pt")
    torch.save({**obj, "meta": {**obj["meta"], "channels": [8, 32]}}, tmp_path / "other.pt")
    with pytest.raises(ChairFeaturesWeightsError, match=r"other\.pt does not fit the network"):
        load_chair_features(tmp_path / "other.pt")
    torch.save({**obj, "meta": {"input_size": 32}}, tmp_path / "nometa.pt")
    with pytest.raises(ChairFeaturesWeightsError, match=r"nometa\.pt has malformed chair-features metadata"):
        load_chair_features(tmp_path / "nometa.pt")
    assert load_chair_features(good).dim == 16


def test_factory_without_weights_explains_and_reads_the_environment(tiny, monkeypatch):
    assert "chairs" in FEATURE_SPACES
    monkeypatch.delenv(CHAIR_FEATURES_ENV, raising=False)
    with pytest.raises(ChairFeaturesWeightsError, match=r"No chair-features weights.*anerf make-chair-features"
                                                        r".*--feature-weights.*ANERF_CHAIR_FEATURES"):
        make_feature_extractor("chairs")
    with pytest.raises(ValueError, match="takes no options"):
        make_feature_extractor("chairs", weights=tiny[0], seed=1)
    with pytest.raises(ValueError, match="weights are only used by the 'inception' and 'chairs'"):
        make_feature_extractor("random-conv", weights=tiny[0])
    monkeypatch.setenv(CHAIR_FEATURES_ENV, str(tiny[0]))
    assert make_feature_extractor("chairs").dim == 32


def test_targets_mask_what_a_style_does_not_use():
    base = sample_chair_params(3)
    stool = ChairParams.from_dict({**base.to_dict(), "back_style": "none", "arm_rests": False,
                                   "base_type": "pedestal", "pedestal_foot": "star"})
    chair = ChairParams.from_dict({**base.to_dict(), "back_style": "slatted", "arm_rests": True,
                                   "base_type": "four_legs", "leg_profile": "tapered"})
    values, relevant, classes = chair_targets([stool, chair], scales=[0.5, 2.0])
    names = [c[0] for c in CONTINUOUS_TARGETS]
    heads = [c[0] for c in CATEGORICAL_TARGETS]
    col = {n: i for i, n in enumerate(names)}
    head = {n: i for i, n in enumerate(heads)}
    assert values.shape == relevant.shape == (2, len(names)) and classes.shape == (2, len(heads))
    for name in ("back_height", "back_slats", "arm_height", "leg_splay", "back_color.r"):
        assert not relevant[0, col[name]], name
    for name in ("star_arms", "foot_radius", "seat_height", "seat_color.g"):
        assert relevant[0, col[name]], name
    for name in ("back_slats", "arm_height", "leg_taper", "leg_splay"):
        assert relevant[1, col[name]], name
    assert not relevant[1, col["back_rungs"]] and not relevant[1, col["star_arms"]]
    assert classes[0, head["arm_rests"]] == -1 and classes[0, head["leg_profile"]] == -1
    assert classes[0, head["pedestal_foot"]] == 0 and classes[1, head["pedestal_foot"]] == -1
    assert classes[1, head["back_style"]] == 1 and classes[1, head["arm_rests"]] == 1
    # lengths are in the rendered units (metres x normalisation scale); angles and ratios are not scaled
    assert values[0, col["seat_height"]] == pytest.approx(0.5 * base.seat_height)
    assert values[1, col["seat_width"]] == pytest.approx(2.0 * base.seat_width)
    assert values[1, col["back_tilt"]] == pytest.approx(base.back_tilt)
    assert values[0, col["seat_color.g"]] == pytest.approx(base.seat_color[1])


def test_command_line(tmp_path, capsys):
    from anerf.cli import build_parser, main
    from anerf.commands.eval import feature_weights

    out = tmp_path / "cf.pt"
    assert main(["make-chair-features", "--out", str(out), "--chairs", "6", "--views", "2", "--res", "32",
                 "--epochs", "1", "--workers", "1", "--batch-size", "4", "--quiet",
                 "--json", str(tmp_path / "summary.json")]) == 0
    text = capsys.readouterr().out
    assert "held-out chairs" in text and "shape R^2" in text and str(out) in text
    fx = make_feature_extractor("chairs", weights=out)
    assert fx.dim == 128 and fx.input_size == 64 and fx.meta["training"]["res"] == 32
    assert (tmp_path / "summary.json").is_file()
    args = build_parser("eval").parse_args(["eval", "run", "--features", "chairs", "--feature-weights", str(out)])
    assert feature_weights(args) == str(out)
    args = build_parser("eval").parse_args(["eval", "run", "--features", "inception", "--inception-weights", "x.pth"])
    assert feature_weights(args) == "x.pth"
    for bad in (["--features", "chairs", "--inception-weights", "x.pth"],
                ["--features", "pixels", "--feature-weights", "x.pth"]):
        with pytest.raises(ValueError):
            feature_weights(build_parser("eval").parse_args(["eval", "run", *bad]))
