"""The command line people know: --version, --device auto, --config FILE (YAML / JSON, flags win),
help kept as written without doubled defaults, checkpoints that load with weights_only=True."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml

from anerf.cli import build_parser, main
from tiny_cli import TINY_FIT, TINY_TRAIN


@pytest.fixture()
def collection(tiny_chairs) -> Path:
    return tiny_chairs


def _parse(argv: list[str]) -> argparse.Namespace:
    return build_parser(argv[0]).parse_args(argv)


def test_version(capsys):
    from anerf import __version__

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out.strip() == f"anerf {__version__}"
    run = subprocess.run([sys.executable, "-m", "anerf.cli", "--version"], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0 and run.stdout.strip() == f"anerf {__version__}"


@pytest.mark.parametrize("command", ["fit", "train"])
def test_device_auto_and_bad_devices(command, capsys):
    args = _parse([command, "D", "--out", "R", "--device", "auto"])
    assert args.device == ("cuda" if torch.cuda.is_available() else "cpu")
    assert _parse([command, "D", "--out", "R", "--device", "cuda:1"]).device == "cuda:1"
    assert _parse([command, "D", "--out", "R"]).device == "cpu"
    with pytest.raises(SystemExit) as exc:
        _parse([command, "D", "--out", "R", "--device", "gpu-please"])
    assert exc.value.code == 2 and "--device" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["fit", "train", "prepare", "view-poses", "render", "eval", "sample"])
def test_help_keeps_examples_and_never_doubles_defaults(command, capsys):
    import importlib

    from anerf.cli import COMMANDS

    with pytest.raises(SystemExit):
        main([command, "--help"])
    text = capsys.readouterr().out
    assert "(default: None)" not in text and "(default: False)" not in text
    # a help that already speaks of its default gets no second "(default: ...)"
    from anerf.cli import HelpFormatter

    parser = build_parser(command)
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[command]
    fmt = HelpFormatter(command)
    for action in sub._actions:
        shown = (fmt._get_help_string(action) or "").replace("%(default)s", "X")
        assert shown.lower().count("default") <= max(1, (action.help or "").lower().count("default")), shown
    doc = importlib.import_module(f"anerf.commands.{COMMANDS[command][0]}").__doc__
    for line in doc.splitlines():  # examples and paragraphs as written, not reflowed
        if line.strip().startswith("anerf "):
            assert line in text, line


@pytest.mark.parametrize("command", ["fit", "train", "prepare"])
def test_every_flag_has_help(command):
    parser = build_parser(command)
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[command]
    missing = [a.option_strings or a.dest for a in sub._actions if not a.help]
    assert not missing


def test_fit_config_file_round_trip_and_flags_win(collection, tmp_path, capsys):
    from anerf.commands.fit import config_from_args

    scene = collection / "chair_00000"
    assert main(["fit", str(scene), "--out", str(tmp_path / "a"), "--iters", "2", "--seed", "3", *TINY_FIT]) == 0
    capsys.readouterr()
    first = json.loads((tmp_path / "a" / "config.json").read_text())
    # the whole config.json repeats the run exactly (its "config" section, kind checked)
    assert main(["fit", str(scene), "--out", str(tmp_path / "b"), "--config", str(tmp_path / "a" / "config.json"),
                 "--quiet"]) == 0
    capsys.readouterr()
    assert json.loads((tmp_path / "b" / "config.json").read_text())["config"] == first["config"]
    # YAML and JSON of the section, and flags over the file
    section = first["config"]
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(section))
    (tmp_path / "c.json").write_text(json.dumps(section))
    for name in ("c.yaml", "c.json"):
        cfg = config_from_args(_parse(["fit", str(scene), "--out", "R", "--config", str(tmp_path / name)]))
        assert cfg.to_dict() == config_from_args(_parse(["fit", str(scene), "--out", "R", "--config",
                                                         str(tmp_path / "a" / "config.json")])).to_dict()
        over = config_from_args(_parse(["fit", str(scene), "--out", "R", "--config", str(tmp_path / name),
                                        "--iters", "9", "--rays", "256"]))
        assert over.iters == 9 and over.rays_per_batch == 256 and over.seed == 3
    # a partial file: the preset's values elsewhere; --preset beats the file's preset
    (tmp_path / "p.yaml").write_text("preset: vanilla\nlr: 0.001\nfield:\n  width: 32\n")
    cfg = config_from_args(_parse(["fit", str(scene), "--out", "R", "--config", str(tmp_path / "p.yaml")]))
    from anerf.config import fit_preset

    vanilla = fit_preset("vanilla")
    assert cfg.preset == "vanilla" and cfg.lr == 0.001 and cfg.field.width == 32
    assert cfg.field.depth == vanilla.field.depth and cfg.num_samples == vanilla.num_samples
    cfg = config_from_args(_parse(["fit", str(scene), "--out", "R", "--config", str(tmp_path / "p.yaml"),
                                   "--preset", "fast"]))
    assert cfg.preset == "fast" and cfg.lr == 0.001 and cfg.num_samples == fit_preset("fast").num_samples


def test_config_file_errors_exit_2_naming_the_problem(collection, tmp_path, capsys):
    scene = str(collection / "chair_00000")
    (tmp_path / "bad.yaml").write_text("field:\n  widht: 32\n")
    assert main(["fit", scene, "--out", str(tmp_path / "r"), "--config", str(tmp_path / "bad.yaml"), "--quiet"]) == 2
    assert "field.widht" in capsys.readouterr().err
    (tmp_path / "gan.json").write_text(json.dumps({"kind": "gan", "config": {"batch_size": 2}}))
    assert main(["fit", scene, "--out", str(tmp_path / "r"), "--config", str(tmp_path / "gan.json"), "--quiet"]) == 2
    assert "anerf train" in capsys.readouterr().err
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    assert main(["train", str(collection), "--out", str(tmp_path / "r"), "--config", str(tmp_path / "list.yaml"),
                 "--quiet"]) == 2
    assert "mapping" in capsys.readouterr().err
    assert main(["train", str(collection), "--out", str(tmp_path / "r"), "--config", str(tmp_path / "nope.yaml"),
                 "--quiet"]) == 2
    assert "nope.yaml" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_train_config_file_with_set_and_flags(collection, tmp_path, capsys):
    from anerf.commands.train import config_from_args

    (tmp_path / "t.yaml").write_text("model: hologan\nbatch_size: 4\ng_steps: 3\nhologan:\n  base_channels: 32\n")
    cfg = config_from_args(_parse(["train", "D", "--out", "R", "--config", str(tmp_path / "t.yaml")]))
    assert cfg.model == "hologan" and cfg.preset == "chairs-tiny-hologan" and cfg.batch_size == 4
    assert cfg.g_steps == 3 and cfg.hologan.base_channels == 32
    cfg = config_from_args(_parse(["train", "D", "--out", "R", "--config", str(tmp_path / "t.yaml"),
                                   "--set", "batch_size=6", "--batch-size", "8"]))
    assert cfg.batch_size == 8  # preset < file < --set < flags
    cfg = config_from_args(_parse(["train", "D", "--out", "R", "--config", str(tmp_path / "t.yaml"),
                                   "--set", "batch_size=6"]))
    assert cfg.batch_size == 6
    # a real run, then its config.json repeats it
    assert main(["train", str(collection), "--out", str(tmp_path / "a"), "--iters", "2", *TINY_TRAIN]) == 0
    capsys.readouterr()
    first = json.loads((tmp_path / "a" / "config.json").read_text())["config"]
    again = config_from_args(_parse(["train", str(collection), "--out", "R", "--config",
                                     str(tmp_path / "a" / "config.json")]))
    assert json.loads(json.dumps(again.to_dict())) == first
    # checkpoints are plain data: weights_only=True opens them (no pickle code runs)
    state = torch.load(tmp_path / "a" / "checkpoints" / "latest.pt", map_location="cpu", weights_only=True)
    assert state["step"] == 2


def test_fit_checkpoints_load_with_weights_only(collection, tmp_path, capsys):
    assert main(["fit", str(collection / "chair_00001"), "--out", str(tmp_path / "f"), "--iters", "2",
                 "--preset", "grid", "--eval-views", "1", "--quiet"]) == 0
    capsys.readouterr()
    for name in ("latest.pt", "best.pt"):
        path = tmp_path / "f" / "checkpoints" / name
        if path.is_file():
            state = torch.load(path, map_location="cpu", weights_only=True)
            assert "model" in state
