"""The run folder shared by ``anerf fit`` and ``anerf train`` (anerf.train.run_folder): refusals leave the
folder untouched, budgets extend a run, every step is logged once, signals checkpoint and exit 130 / 143,
files get the umask's mode."""

from __future__ import annotations

import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from anerf.cli import main
from anerf.config import FieldConfig, GanConfig, fit_preset
from anerf.train.adversarial import train
from anerf.train.fit import fit
from anerf.train.run_folder import RunFolderError, config_differences
from tiny_cli import TINY_FIT, TINY_TRAIN

REPO = Path(__file__).resolve().parents[2]



@pytest.fixture()
def scene(tiny_scene):
    return tiny_scene


def _cli(args, cwd, umask=None, wait=True, **kw):
    env = {**os.environ, "PYTHONWARNINGS": "ignore", "PYTHONPATH": str(REPO)}
    cmd = [sys.executable, "-m", "anerf.cli", *map(str, args)]
    pre = (lambda: os.umask(umask)) if umask is not None else None
    if not wait:
        return subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                preexec_fn=pre, **kw)
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, preexec_fn=pre, timeout=600, **kw)


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else b"<dir>") for p in sorted(folder.rglob("*"))}


def _steps(run: Path) -> list[int]:
    return [json.loads(line)["step"] for line in (run / "metrics.jsonl").read_text().splitlines()]


def _strict(text: str):
    def bad(name):
        raise AssertionError(f"non-strict JSON constant {name}")
    return json.loads(text, parse_constant=bad)


def test_fit_cli_refusals_leave_the_folder_untouched(scene, tmp_path, capsys):
    run = tmp_path / "run"
    res = _cli(["fit", scene, "--out", run, "--iters", "2", "--eval-every", "2", *TINY_FIT], tmp_path, umask=0o027)
    assert res.returncode == 0, res.stderr
    out = _strict(res.stdout.strip().splitlines()[-1])  # test_ssim is NaN below 11 px (here 10): printed as null
    assert out["step"] == 2 and out["test_ssim"] is None
    # files honour the umask (the atomic writer's 0600 temporary does not survive the rename)
    for f in ("config.json", "checkpoints/latest.pt", "renders/test_000.png"):
        assert stat.S_IMODE((run / f).stat().st_mode) == 0o640, f
    before = _snapshot(run)

    # the same options on other data (a copy elsewhere): refused, nothing written
    other = tmp_path / "other"
    shutil.copytree(scene, other)
    assert main(["fit", str(other), "--out", str(run), "--iters", "2", "--eval-every", "2", *TINY_FIT]) == 2
    err = capsys.readouterr().err
    assert "other data" in err and str(other) in err
    # other options: refused, naming the field; train into a fit run: refused
    assert main(["fit", str(scene), "--out", str(run), "--iters", "2", "--eval-every", "2", "--seed", "3",
                 *TINY_FIT]) == 2
    assert "differs in: seed" in capsys.readouterr().err
    assert main(["train", str(scene), "--out", str(run), "--iters", "1", "--quiet"]) == 2
    assert "anerf fit run" in capsys.readouterr().err
    assert _snapshot(run) == before

    # same data, changed on disk (a training view removed): refused by the fingerprint
    changed = tmp_path / "changed"
    shutil.copytree(scene, changed)
    run2 = tmp_path / "run2"
    assert main(["fit", str(changed), "--out", str(run2), "--iters", "1", "--eval-every", "1", *TINY_FIT]) == 0
    meta = json.loads((changed / "transforms_train.json").read_text())
    meta["frames"] = meta["frames"][:-1]
    (changed / "transforms_train.json").write_text(json.dumps(meta))
    before2 = _snapshot(run2)
    capsys.readouterr()
    assert main(["fit", str(changed), "--out", str(run2), "--iters", "2", "--eval-every", "1", *TINY_FIT]) == 2
    assert "has changed" in capsys.readouterr().err and _snapshot(run2) == before2


def test_foreign_unrelated_and_unwritable_outputs(scene, tmp_path, capsys):
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "config.json").write_text('{"learning_rate": 0.1}')
    unrelated = tmp_path / "unrelated"
    unrelated.mkdir()
    (unrelated / "metrics.jsonl").write_text('{"my": "own log"}\n')
    garbled = tmp_path / "garbled"
    garbled.mkdir()
    (garbled / "config.json").write_text("not json at all")
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    cases = [(foreign, "no 'config' section"), (unrelated, "not a run folder"), (garbled, "not a run's config.json"),
             (a_file, "is a file, not a folder"), (a_file / "run", "is a file, not a folder")]
    for cmd in ("fit", "train"):
        for out, message in cases:
            before = _snapshot(out) if out.is_dir() else None
            assert main([cmd, str(scene), "--out", str(out), "--iters", "1", "--quiet"]) == 2, (cmd, out)
            err = capsys.readouterr().err
            assert message in err and "Traceback" not in err, (cmd, out, err)
            if before is not None:
                assert _snapshot(out) == before
    # eval / render / sample check their outputs before the work
    assert main(["eval", str(foreign), "--json", str(a_file / "r.json"), "--n", "4"]) == 2
    assert "--json" in capsys.readouterr().err
    assert main(["render", str(foreign), "--orbit", "--out", str(a_file / "r")]) == 2
    assert "is a file" in capsys.readouterr().err
    assert main(["sample", str(foreign), "--out", str(a_file / "s")]) == 2
    assert "is a file" in capsys.readouterr().err
    assert main(["view-poses", "--sampler", "sphere", "--out", str(a_file / "p.png")]) == 2
    assert "is a file" in capsys.readouterr().err


def _tiny_fit(iters):
    cfg = fit_preset("fast")
    cfg.iters, cfg.rays_per_batch, cfg.eval_every, cfg.log_every, cfg.checkpoint_every = iters, 128, 2, 1, 2
    cfg.eval_views, cfg.final_renders = 1, False
    cfg.field.view_dependent = True
    return cfg


def test_fit_extends_a_finished_run_and_logs_each_step_once(scene, tmp_path):
    run = tmp_path / "run"
    fit(scene, run, _tiny_fit(4), progress=False)
    assert _steps(run) == [1, 2, 3, 4]
    # a kill -9 after a log line but before its checkpoint, and a torn last line
    with (run / "metrics.jsonl").open("a") as fh:
        fh.write(json.dumps({"step": 5, "seconds": 1.0}) + "\n" + '{"step": 6, "sec')
    (run / "checkpoints" / ".latest.pt.abcd1234.tmp").write_bytes(b"half a checkpoint")
    fit(scene, run, _tiny_fit(7), progress=False)  # a larger budget: resumes from step 4
    assert _steps(run) == [1, 2, 3, 4, 5, 6, 7]
    assert torch.load(run / "checkpoints" / "latest.pt", weights_only=False)["step"] == 7
    assert not list(run.rglob(".*.tmp"))
    assert json.loads((run / "config.json").read_text())["config"]["iters"] == 7
    cfg = _tiny_fit(7)
    cfg.minutes, cfg.iters = 5.0, None  # --minutes instead of --iters: also only a budget
    assert config_differences(cfg.to_dict(), _tiny_fit(7).to_dict()) == []
    cfg.lr = 0.5
    assert config_differences(cfg.to_dict(), _tiny_fit(7).to_dict()) == ["lr"]


def _images(path, n=4, size=16, seed=0):
    path.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    for i in range(n):
        img = np.full((size, size, 3), 255, np.uint8)
        img[4:12, 4:12] = rng.integers(0, 200, 3)
        Image.fromarray(img).save(path / f"img_{i:03d}.png")
    return path


def _tiny_gan(iters) -> GanConfig:
    return GanConfig(preset="test", resolution=16,
                     field=FieldConfig(pos_bands=2, dir_bands=1, width=16, depth=2, skips=(), color_width=8,
                                       view_dependent=False),
                     shape_dim=4, appearance_dim=2, num_samples=6, patch_size=8, min_scale=0.5, disc_channels=8,
                     disc_max_channels=16, optimizer="adam", batch_size=2, iters=iters, log_every=1,
                     sample_every=100, eval_every=0, checkpoint_every=2, render_chunk=512)


def test_train_extends_refuses_other_data_and_logs_each_step_once(tmp_path):
    data = _images(tmp_path / "imgs")
    run = tmp_path / "run"
    train(data, run, _tiny_gan(3), progress=False)
    assert _steps(run) == [1, 2, 3]
    with (run / "metrics.jsonl").open("a") as fh:
        fh.write(json.dumps({"step": 4}) + "\n")  # logged, then killed before the checkpoint
    out = train(data, run, _tiny_gan(5), progress=False)  # extended: "differs in: iters" no more
    assert out["step"] == 5 and _steps(run) == [1, 2, 3, 4, 5]

    before = _snapshot(run)
    other = _images(tmp_path / "other", seed=1)
    with pytest.raises(RunFolderError, match="other data"):
        train(other, run, _tiny_gan(6), progress=False)
    _images(data, n=5)  # the same folder with another image: the fingerprint differs
    with pytest.raises(RunFolderError, match="has changed"):
        train(data, run, _tiny_gan(6), progress=False)
    assert _snapshot(run) == before


def _wait_for_log(run: Path, proc, timeout=300.0) -> None:
    t0 = time.time()
    while time.time() - t0 < timeout:
        if (run / "metrics.jsonl").is_file() and (run / "metrics.jsonl").read_text().count("\n") >= 1:
            return
        if proc.poll() is not None:
            raise AssertionError(f"exited early ({proc.returncode}): {proc.stderr.read()}")
        time.sleep(0.2)
    raise AssertionError("no log line")


@pytest.mark.parametrize("cmd,sig,code", [("fit", signal.SIGTERM, 143), ("train", signal.SIGINT, 130)])
def test_a_signal_checkpoints_exits_128_plus_signal_and_the_rerun_resumes(scene, tmp_path, cmd, sig, code):
    run = tmp_path / "run"
    extra = ["--eval-every", "1", *TINY_FIT] if cmd == "fit" else TINY_TRAIN
    proc = _cli([cmd, scene, "--out", run, "--iters", "100000", *extra], tmp_path, wait=False)
    try:
        _wait_for_log(run, proc)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == code, err
    assert "interrupted" in err and "Traceback" not in err
    state = torch.load(run / "checkpoints" / "latest.pt", weights_only=False)
    steps = _steps(run)
    assert state["step"] == steps[-1] >= 1
    # the same command with a budget just past the checkpoint resumes there
    res = _cli([cmd, scene, "--out", run, "--iters", str(state["step"] + 1), *extra], tmp_path)
    assert res.returncode == 0, res.stderr
    assert _steps(run) == sorted(set(_steps(run))) and _steps(run)[-1] == state["step"] + 1
