"""Absurd inputs get named errors (exit 2, the file / key / flag named, no traceback): non-finite and
mistyped settings, YAML alias bombs, sizes that cannot fit in memory, malformed boxes and images."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from anerf.cli import main

REPO = Path(__file__).resolve().parents[1]


def _cli_error(argv: list[str], capsys) -> str:
    """Run ``anerf ARGV``; assert exit status 2 without a traceback; returns stderr."""
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    return err


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


# ----------------------------------------------------------------------------- non-finite and mistyped settings
@pytest.mark.parametrize("text, key", [
    ("grid:\n  grid_lr: .nan\n", "FitConfig.grid.grid_lr"),
    ("grid:\n  grid_lr: NaN\n", "FitConfig.grid.grid_lr"),  # YAML reads a plain NaN as a string
    ("lr: .inf\n", "FitConfig.lr"),
    ("occupancy:\n  ema_decay: .nan\n", "FitConfig.occupancy.ema_decay"),
    ("field:\n  width: abc\n", "FitConfig.field.width"),
    ("seed: 1.0e23\n", "FitConfig.seed"),  # YAML 1.1: a string
    ("seed: 100000000000000000000000\n", "FitConfig.seed"),
    ("eval_at_seconds: [1.0, .nan]\n", "FitConfig.eval_at_seconds[1]"),
    ("grid:\n  step_cells: 0\n", "FitConfig.grid.step_cells"),
])
def test_fit_config_file_with_a_bad_value_names_the_key(tiny_scene, tmp_path, capsys, text, key):
    cfg = _write(tmp_path / "c.yaml", text)
    err = _cli_error(["fit", str(tiny_scene), "--out", str(tmp_path / "run"), "--config", str(cfg), "--quiet"], capsys)
    assert f"{key}:" in err
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("override, key", [
    ("triplane.blob_radius=nan", "GanConfig.triplane.blob_radius"),
    ("lr_d=inf", "GanConfig.lr_d"),
    ("field.width=abc", "GanConfig.field.width"),
    ("field.pos_bands=auto", "GanConfig.field.pos_bands"),
    ("r1_weight=nan", "GanConfig.r1_weight"),
])
def test_train_set_with_a_bad_value_names_the_key(tiny_chairs, tmp_path, capsys, override, key):
    err = _cli_error(["train", str(tiny_chairs), "--out", str(tmp_path / "run"), "--preset", "chairs-tiny-mlp",
                      "--set", override, "--quiet"], capsys)
    assert f"{key}:" in err
    assert not (tmp_path / "run").exists()


def test_every_float_setting_is_checked_finite():
    """Each float setting of both schemas, set to NaN, is refused by name (none slips through)."""
    import dataclasses

    from anerf.config import fit_preset, gan_preset

    def float_keys(obj, where=""):
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if isinstance(value, dict) and not f.metadata.get("setting", True):
                for k, sec in value.items():
                    yield from float_keys(sec, f"{where}{k}.")
            elif dataclasses.is_dataclass(value):
                yield from float_keys(value, f"{where}{f.name}.")
            elif "float" in str(f.type) and not str(f.type).startswith("tuple"):
                yield f"{where}{f.name}"

    for make, w in ((lambda: fit_preset("fast"), "FitConfig"), (lambda: gan_preset("chairs64"), "GanConfig")):
        keys = list(float_keys(make()))
        assert len(keys) > 15
        for key in keys:
            cfg = make()
            *path, name = key.split(".")
            target = cfg
            for part in path:
                target = getattr(target, part)
            setattr(target, name, float("nan"))
            with pytest.raises(ValueError, match=rf"{w}\..*\b{name}\b") as info:  # "min_scale / max_scale" too
                cfg.validate()
            assert "nan" in str(info.value), key


# ----------------------------------------------------------------------------- YAML
BOMB = "".join(f"{a}: &{a} [{', '.join([f'*{p}'] * 9) if p else ', '.join(['lol'] * 9)}]\n"
               for p, a in zip(" abcdefgh", "abcdefghi"))


@pytest.mark.parametrize("command", ["fit", "train"])
def test_yaml_alias_bomb_is_refused_naming_the_file(tmp_path, capsys, command):
    cfg = _write(tmp_path / "bomb.yaml", BOMB)
    err = _cli_error([command, str(tmp_path / "data"), "--out", str(tmp_path / "run"), "--config", str(cfg)], capsys)
    assert str(cfg) in err and "aliases" in err and "line 1" in err


def test_anchors_are_refused_too(tmp_path, capsys):
    cfg = _write(tmp_path / "a.yaml", "field: &f {width: 32}\noccupancy:\n  enabled: true\n")
    err = _cli_error(["fit", str(tmp_path), "--out", str(tmp_path / "run"), "--config", str(cfg)], capsys)
    assert "anchors" in err


def test_a_huge_value_is_cut_in_the_message(tmp_path, capsys):
    cfg = _write(tmp_path / "c.json", json.dumps({"field": list(range(100000))}))
    err = _cli_error(["fit", str(tmp_path), "--out", str(tmp_path / "run"), "--config", str(cfg)], capsys)
    assert "'field' is a section" in err and len(err) < 500

    cfg = _write(tmp_path / "d.json", json.dumps({"num_samples": "x" * 100000}))
    err = _cli_error(["fit", str(tmp_path), "--out", str(tmp_path / "run"), "--config", str(cfg)], capsys)
    assert "FitConfig.num_samples" in err and len(err) < 500


# ----------------------------------------------------------------------------- sizes that cannot fit
def _edited_scene(src: Path, dst: Path, edit) -> Path:
    """A copy of the dataset ``src`` whose transforms files ``edit(meta)`` changes."""
    shutil.copytree(src, dst)
    for f in dst.glob("transforms*.json"):
        meta = json.loads(f.read_text())
        edit(meta)
        f.write_text(json.dumps(meta))
    return dst


def _set(**values):
    return lambda meta: meta.update(values)


FIT = ["--preset", "fast", "--iters", "2", "--rays", "64", "--eval-views", "1", "--quiet"]


@pytest.mark.parametrize("edit, flags, names", [
    (_set(fl_x=1e12, fl_y=1e12), [], ["a training step", "--rays", "focal length"]),
    (_set(w=100000, h=100000), [], ["100000x100000", "--downscale", "'w' / 'h'"]),
    (_set(aabb=[[-1e6] * 3, [1e6] * 3]), [], ["a training step", "aabb"]),
    (_set(), ["--rays", "100000000"], ["100000000 rays", "--rays"]),
    (_set(), ["--downscale", "0.001"], ["10000x10000", "--downscale"]),
    (_set(w=8000, h=8000), [], ["8000x8000", "--downscale"]),  # 8000 px images at full size
])
def test_sizes_that_cannot_fit_are_refused_with_the_estimate(tiny_scene, tmp_path, capsys, monkeypatch, edit, flags,
                                                              names):
    monkeypatch.setenv("ANERF_MEMORY_LIMIT", "2G")  # the same refusal on any machine
    data = _edited_scene(tiny_scene, tmp_path / "d", edit)
    err = _cli_error(["fit", str(data), "--out", str(tmp_path / "run"), *FIT, *flags], capsys)
    assert "needs at least" in err and "more than the 2.0 GB" in err
    for name in names:
        assert name in err
    assert not (tmp_path / "run" / "config.json").exists()


def test_the_same_scene_at_sane_sizes_fits(tiny_scene, tmp_path, capsys, monkeypatch):
    """The reference of the refusals above: the limit and the estimates leave a real run alone."""
    monkeypatch.setenv("ANERF_MEMORY_LIMIT", "2G")
    assert main(["fit", str(tiny_scene), "--out", str(tmp_path / "run"), *FIT]) == 0


def test_memory_limit_and_estimate_units():
    from anerf.limits import TooLarge, check_memory, format_bytes

    assert format_bytes(160e9) == "149.0 GB" and format_bytes(512) == "512 B"
    check_memory("x", 2 ** 30, "y", limit=2 ** 30)
    with pytest.raises(TooLarge, match=r"x needs at least 1\.0 GB, more than the 1023\.0 MB .*change y"):
        check_memory("x", 2 ** 30, "y", limit=2 ** 30 - 2 ** 20)
    with pytest.raises(TooLarge):
        check_memory("x", float("nan"), "y", limit=2 ** 30)


def test_train_resolution_that_cannot_fit(tiny_chairs, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("ANERF_MEMORY_LIMIT", "8G")
    err = _cli_error(["train", str(tiny_chairs), "--out", str(tmp_path / "run"), "--preset", "chairs-tiny-mlp",
                      "--resolution", "100000", "--quiet"], capsys)
    assert "100000x100000" in err and "--resolution" in err


def test_a_decompression_bomb_png_is_named(tiny_scene, tmp_path, capsys):
    from PIL import Image

    data = _edited_scene(tiny_scene, tmp_path / "d", _set())
    bomb = data / "train" / "r_000.png"
    Image.new("1", (20000, 20000)).save(bomb)  # 400 Mpx: beyond PIL's guard
    err = _cli_error(["fit", str(data), "--out", str(tmp_path / "run"), *FIT], capsys)
    assert str(bomb) in err and "too large to decode" in err


def test_prepare_res_beyond_the_framebuffer(tmp_path, capsys):
    err = _cli_error(["prepare", "--procedural", "1", "--res", "100000", "--out", str(tmp_path / "p")], capsys)
    assert "argument --res" in err and not (tmp_path / "p").exists()


# ----------------------------------------------------------------------------- malformed inputs
@pytest.mark.parametrize("aabb", [[1, 2], "abc", [[0, 0, 0], [1, 1]], [[1, 1, 1], [-1, -1, -1]], [[0, 0, 0], [1, 1, None]]])
@pytest.mark.parametrize("command", ["fit", "view-poses"])
def test_a_bad_aabb_names_the_file_and_field(tiny_scene, tmp_path, capsys, aabb, command):
    data = _edited_scene(tiny_scene, tmp_path / "d", _set(aabb=aabb))
    argv = (["fit", str(data), "--out", str(tmp_path / "run"), *FIT] if command == "fit"
            else ["view-poses", str(data), "--out", str(tmp_path / "p.png")])
    err = _cli_error(argv, capsys)
    assert "transforms" in err and "field 'aabb'" in err


def test_a_tiny_aabb_whose_batches_have_no_samples_trains_on(tiny_scene, tmp_path, capsys):
    data = _edited_scene(tiny_scene, tmp_path / "d", _set(aabb=[[-0.001] * 3, [0.001] * 3]))
    assert main(["fit", str(data), "--out", str(tmp_path / "run"), *FIT]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["step"] == 2


def test_greyscale_images_are_read_as_rgb(tiny_scene, tmp_path):
    from PIL import Image

    from anerf.data.scene_data import load_scene_data

    data = _edited_scene(tiny_scene, tmp_path / "d", _set())
    for p in data.glob("*/r_*.png"):
        if "_mask" not in p.name and "_depth" not in p.name:
            Image.open(p).convert("L").save(p)
    grey = np.asarray(Image.open(data / "train" / "r_000.png"), dtype=np.float32) / 255
    scene, _ = load_scene_data(data)
    assert scene.train_rgb.shape[-1] == 3
    for c in range(3):  # every channel the grey value
        np.testing.assert_allclose(scene.train_rgb[0, ..., c].numpy(), grey, atol=1e-6)


def test_one_image_llff_has_a_training_view(shared_data, tmp_path):
    from PIL import Image

    fern = shared_data / "llff_fern"
    one = tmp_path / "one"
    (one / "images_8").mkdir(parents=True)
    np.save(one / "poses_bounds.npy", np.load(fern / "poses_bounds.npy")[:1])
    first = sorted((fern / "images_8").iterdir())[0]
    Image.open(first).resize((64, 48)).save(one / "images_8" / first.name)  # small: a fast test
    from anerf.data.scene_data import load_scene_data

    with pytest.warns(UserWarning, match="1 view"):  # the every-8th hold-out took the only view
        data, _ = load_scene_data(one)
    assert len(data.train) == 1 and len(data.test) == 1 and data.train_rgb.shape[0] == 1


def test_train_minutes_beyond_a_century(tiny_chairs, tmp_path, capsys):
    err = _cli_error(["train", str(tiny_chairs), "--out", str(tmp_path / "run"), "--preset", "chairs-tiny-mlp",
                      "--minutes", "1e308", "--quiet"], capsys)
    assert "GanConfig.minutes" in err


@pytest.mark.parametrize("command", ["fit", "train"])
def test_device_cuda_without_cuda_is_named(tiny_scene, tmp_path, capsys, command):
    import torch

    if torch.cuda.is_available():
        pytest.skip("CUDA is available here")
    err = _cli_error([command, str(tiny_scene), "--out", str(tmp_path / "run"), "--device", "cuda", "--quiet"], capsys)
    assert "--device cuda" in err and "cpu" in err
    assert not (tmp_path / "run").exists()


def test_render_with_a_truncated_config_json(tiny_scene, tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["fit", str(tiny_scene), "--out", str(run), *FIT]) == 0
    text = (run / "config.json").read_text()
    (run / "config.json").write_text(text[:len(text) // 2])
    err = _cli_error(["render", str(run), "--orbit", "--frames", "1", "--out", str(tmp_path / "r")], capsys)
    assert str(run / "config.json") in err
