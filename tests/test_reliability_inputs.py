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
