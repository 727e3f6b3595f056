"""The local discriminator (``disc_local_scale``): a second D on patches at a finer pixel density, beside
the whole-frame D; its configuration errors, both D's learning, its log and an exact resume."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from anerf.config import GanConfig
from anerf.train.adversarial import train
from anerf.train.gan_run import load_run
from anerf.train.gan_schedules import local_weight_at
from tiny_configs import tiny_triplane


@pytest.fixture(scope="module")
def chairs(tmp_path_factory):
    from tiny_data import prepare_posed_chairs

    return prepare_posed_chairs(tmp_path_factory.mktemp("chairs"), objects=3, views=6, resolution=32)


def _tiny(**kw) -> GanConfig:
    """tiny_triplane with D on the silhouette, no blur or opacity prior, 4 iterations, the local D at half the image."""
    return tiny_triplane(**{**dict(blur_sigma=0.0, blur_fraction=0.33, opacity_prior=0.0, disc_alpha=True, iters=4,
                                   sample_every=100, eval_every=0, eval_samples=256, checkpoint_every=100,
                                   disc_local_scale=0.5), **kw})


def test_the_settings_are_checked_by_name():
    assert _tiny().validate().local_resolution == 32 and GanConfig().local_resolution == 0
    for kw, match in ((dict(disc_local_scale=1.0), "disc_local_scale: must lie in"),
                      (dict(disc_local_scale=-0.1), "disc_local_scale: must lie in"),
                      (dict(full_frames=False, patch_size=8), "complements a whole-frame D"),
                      (dict(disc_local_scale=0.3), "whole number of pixels"),
                      (dict(disc_local_weight=-1.0), "disc_local_weight: must be >= 0"),
                      (dict(disc_local_start=1.0), "disc_local_start: must lie in"),
                      (dict(disc_local_scale=0.0, disc_local_start=0.5), "disc_local_start: schedules the local"),
                      (dict(disc_local_ramp=-0.1), "disc_local_ramp: must lie in"),
                      (dict(disc_local_start=0.5, disc_local_ramp=0.6), r"disc_local_ramp: must lie in \[0, 1 - "),
                      (dict(disc_local_ramp=float("nan")), "disc_local_ramp: must lie in"),
                      (dict(disc_local_scale=0.0, disc_local_ramp=0.5), "disc_local_ramp: ramps the local"),
                      (dict(disc_local_fraction=0.0), "disc_local_fraction: must lie in"),
                      (dict(disc_local_fraction=1.5), "disc_local_fraction: must lie in"),
                      (dict(disc_local_fraction=float("nan")), "disc_local_fraction: must lie in"),
                      (dict(disc_local_opacity_prior=-1.0), "disc_local_opacity_prior: must be >= 0"),
                      (dict(disc_local_scale=0.0, disc_local_opacity_prior=1.0), "disc_local_opacity_prior: acts on")):
        with pytest.raises(ValueError, match=match):
            _tiny(**kw).validate()


def test_both_discriminators_learn_and_the_log_has_the_local_one(chairs, tmp_path):
    from anerf.models.gan import registry
    from anerf.models.gan.discriminator import TwoScaleDiscriminator
    from anerf.models.gan.settings import GanSettings

    cfg = _tiny()
    out = train(chairs, tmp_path / "run", cfg, progress=False)
    assert out["step"] == 4 and np.isfinite(out["d_loss"]) and np.isfinite(out["g_loss"])
    recs = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    steps = [r for r in recs if "d_loss" in r]
    assert all(0.0 < r["d_local_real"] < 1.0 and 0.0 < r["d_local_fake"] < 1.0 for r in steps)
    r, saved = load_run(tmp_path / "run")
    assert isinstance(r.D, TwoScaleDiscriminator) and r.D.whole.in_channels == r.D.local.in_channels == 4
    # the trainer's initial weights (seeded, G then D), against the trained ones: every tensor of both moved
    torch.manual_seed(cfg.seed)
    _, d0 = registry.build_models(cfg, GanSettings.from_dict(saved["derived"]))
    trained = r.D.state_dict()
    for name, p0 in d0.state_dict().items():
        assert not torch.equal(p0, trained[name]), name
    assert any(n.startswith("local.") for n in trained) and any(n.startswith("whole.") for n in trained)


def test_the_local_term_enters_g_loss_and_a_resumed_run_is_exact(chairs, tmp_path):
    full = train(chairs, tmp_path / "full", _tiny(), progress=False)
    assert full["step"] == 4
    _assert_a_run_split_at_step_2_repeats(chairs, tmp_path, _step_records(tmp_path / "full"))
    # the same first D step (same draws); G's loss without the local term differs
    unweighted = train(chairs, tmp_path / "w0", _tiny(iters=1, disc_local_weight=0.0), progress=False)
    weighted = train(chairs, tmp_path / "w1", _tiny(iters=1), progress=False)
    assert unweighted["last_d_loss"] == weighted["last_d_loss"]
    assert unweighted["last_g_loss"] != weighted["last_g_loss"]


def _step_records(run):
    return [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines() if "d_loss" in x]


def _assert_a_run_split_at_step_2_repeats(chairs, tmp_path, whole: list[dict], **kw) -> None:
    """``_tiny(**kw)`` trained 2 steps, then resumed to the end, logs the losses of ``whole`` (its run in one go)."""
    train(chairs, tmp_path / "split", _tiny(**kw), progress=False, max_steps=2)
    train(chairs, tmp_path / "split", _tiny(**kw), progress=False)
    for a, b in zip(whole[2:], _step_records(tmp_path / "split")[2:], strict=True):
        assert (a["last_d_loss"], a["last_g_loss"]) == (b["last_d_loss"], b["last_g_loss"])


def test_a_late_local_d_leaves_the_first_steps_as_they_were_and_resumes_across_the_switch(chairs, tmp_path):
    """disc_local_start 0.5 of 4 iterations: steps 0-1 are those of a run without a local D (same draws, the
    whole-frame D built first with the same weights), steps 2-3 have the local D's terms; a run split at the
    switch repeats the uninterrupted one."""
    train(chairs, tmp_path / "none", _tiny(disc_local_scale=0.0), progress=False)
    train(chairs, tmp_path / "late", _tiny(disc_local_start=0.5), progress=False)
    none, late = _step_records(tmp_path / "none"), _step_records(tmp_path / "late")
    assert [r["progress"] for r in late] == [0.0, 0.25, 0.5, 0.75]
    for a, b in zip(none[:2], late[:2]):
        assert (a["last_d_loss"], a["last_g_loss"]) == (b["last_d_loss"], b["last_g_loss"])
        assert "d_local_real" not in b
    assert all("d_local_real" in r for r in late[2:])
    assert none[2]["last_d_loss"] != late[2]["last_d_loss"]
    _assert_a_run_split_at_step_2_repeats(chairs, tmp_path, late, disc_local_start=0.5)


def test_the_local_weight_is_zero_before_the_start_then_ramps_linearly_to_its_value():
    cfg = _tiny(disc_local_start=0.25, disc_local_ramp=0.5, disc_local_weight=2.0).validate()
    assert [local_weight_at(cfg, p) for p in (0.0, 0.2, 0.25, 0.5, 0.75, 1.0)] == [0.0, 0.0, 0.0, 1.0, 2.0, 2.0]
    assert local_weight_at(_tiny(disc_local_start=0.25), 0.25) == 1.0  # no ramp: the whole weight at the start
    assert local_weight_at(_tiny(disc_local_scale=0.0), 0.5) == 0.0  # no local D, no term


def test_a_ramped_local_term_starts_as_a_run_without_it_and_resumes_within_the_ramp(chairs, tmp_path):
    """disc_local_ramp 0.5 of 4 iterations: G's local weight 0, 0.5, 1, 1; at weight 0 the step is that of a run
    whose local term weighs nothing (the local D learns in both); a run split inside the ramp repeats it."""
    train(chairs, tmp_path / "w0", _tiny(disc_local_weight=0.0), progress=False)
    train(chairs, tmp_path / "ramp", _tiny(disc_local_ramp=0.5), progress=False)
    w0, ramp = _step_records(tmp_path / "w0"), _step_records(tmp_path / "ramp")
    assert [r["local_weight"] for r in ramp] == [0.0, 0.5, 1.0, 1.0]
    assert (w0[0]["last_d_loss"], w0[0]["last_g_loss"]) == (ramp[0]["last_d_loss"], ramp[0]["last_g_loss"])
    assert w0[1]["last_g_loss"] != ramp[1]["last_g_loss"]
    _assert_a_run_split_at_step_2_repeats(chairs, tmp_path, ramp, disc_local_ramp=0.5)


def test_a_local_fraction_shows_the_local_d_that_share_of_the_batch_in_both_phases(chairs, tmp_path, monkeypatch):
    """disc_local_fraction 0.5 of a batch of 4: every local D call (real and fake patches, D and G phases) sees
    2 images, the whole-frame D all 4; at 1 the local D sees the whole batch."""
    from anerf.train.gan_steps import GanSteps

    seen = {True: [], False: []}
    d_call = GanSteps.d_call

    def spy(self, x, poses, blur, local=False):
        seen[local].append(x.shape[0])
        return d_call(self, x, poses, blur, local=local)

    monkeypatch.setattr(GanSteps, "d_call", spy)
    out = train(chairs, tmp_path / "half", _tiny(batch_size=4, iters=2, disc_local_fraction=0.5), progress=False)
    assert np.isfinite(out["d_loss"]) and np.isfinite(out["g_loss"])
    assert seen[True] == [2] * 6 and seen[False] == [4] * 6  # 2 steps x (real, fake, G)
    seen[True].clear(), seen[False].clear()
    train(chairs, tmp_path / "all", _tiny(batch_size=4, iters=2), progress=False)
    assert seen[True] == seen[False] == [4] * 6


def test_the_local_opacity_prior_adds_its_weight_times_the_patches_prior_to_g_loss(chairs, tmp_path, monkeypatch):
    """One step with the frames' prior at 0.5 (no ramp): with disc_local_opacity_prior 2, G's loss is that of the
    run without it (the same draws, the same D step) plus 2 x 0.5 x the local patches' mean 4 o (1 - o)."""
    from anerf.train import gan_steps

    values = []
    prior = gan_steps.opacity_binary_prior

    def spy(opacity):
        v = prior(opacity)
        values.append((tuple(opacity.shape), float(v)))
        return v

    monkeypatch.setattr(gan_steps, "opacity_binary_prior", spy)
    kw = dict(iters=1, opacity_prior=0.5, opacity_prior_fraction=0.0)
    off = train(chairs, tmp_path / "off", _tiny(**kw), progress=False)
    assert [shape for shape, _ in values] == [(2, 16, 16)]  # the frames' prior alone
    frames = values[0][1]
    values.clear()
    on = train(chairs, tmp_path / "on", _tiny(disc_local_opacity_prior=2.0, **kw), progress=False)
    # the local patches' prior first (their render comes first), then the frames'
    assert [shape for shape, _ in values] == [(2, 16, 16), (2, 16, 16)]
    assert on["last_d_loss"] == off["last_d_loss"]
    local = values[0][1]
    assert values[1][1] == frames and 0.0 < local < 1.0
    assert on["last_g_loss"] == pytest.approx(off["last_g_loss"] + 2.0 * 0.5 * local, rel=1e-5, abs=1e-6)
