"""Run safety: nothing a user owns is overwritten, one writer per run folder, checkpoints at their cadence,
diverging runs stopped with their last finite checkpoint kept, unreadable checkpoints named or passed over,
hand-edited derived values refused, outputs checked before the data is read."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from anerf.cli import main
from tiny_cli import TINY_FIT, TINY_TRAIN

REPO = Path(__file__).resolve().parents[1]


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else b"<dir>") for p in sorted(folder.rglob("*"))}


def _strict_lines(path: Path) -> list[dict]:
    def bad(name):
        raise AssertionError(f"{path}: non-strict JSON constant {name}")
    return [json.loads(line, parse_constant=bad) for line in path.read_text().splitlines()]


def _finite_state(state) -> bool:
    from anerf.train.divergence import nonfinite_entries

    return not nonfinite_entries(state)


@pytest.fixture(scope="module")
def fit_run(tiny_scene, tmp_path_factory) -> Path:
    """A 2-step fit with an evaluation at step 2: config.json, latest.pt and best.pt."""
    run = tmp_path_factory.mktemp("fit_run") / "run"
    assert main(["fit", str(tiny_scene), "--out", str(run), "--iters", "2", "--eval-every", "2", "--no-tensorboard",
                 *TINY_FIT]) == 0
    assert (run / "checkpoints" / "best.pt").is_file()
    return run


@pytest.fixture(scope="module")
def train_run(tiny_chairs, tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("train_run") / "run"
    assert main(["train", str(tiny_chairs), "--out", str(run), "--iters", "2", "--no-tensorboard", *TINY_TRAIN]) == 0
    return run


def _copy(run: Path, tmp_path: Path, name: str = "copy") -> Path:
    dst = tmp_path / name
    shutil.copytree(run, dst)
    return dst


# ----------------------------------------------------------------------------- 1. prepare owns its --out
def test_prepare_refuses_a_folder_it_does_not_own(tmp_path, capsys):
    user = tmp_path / "dataset_copy"
    user.mkdir()
    frames = {"camera_angle_x": 0.7, "frames": [{"file_path": f"./train/r_{k}"} for k in range(100)]}
    (user / "transforms_train.json").write_text(json.dumps(frames))
    (user / ".chapter3.tex.tmp").write_text("a user's file")
    before = _snapshot(user)
    assert main(["prepare", "--procedural", "1", "--out", str(user), "--views", "2", "--res", "8", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "not a folder of anerf prepare" in err and "transforms_train.json" in err
    assert _snapshot(user) == before  # 100 frames still, the user's temporary still there
    # a prepare.json of someone else does not make the folder ours
    (user / "prepare.json").write_text('{"what": "my own notes"}')
    assert main(["prepare", "--procedural", "1", "--out", str(user), "--views", "2", "--res", "8", "--quiet"]) == 2
    assert "not written by anerf prepare" in capsys.readouterr().err


def test_prepare_resume_removes_only_the_temporaries_of_its_own_files(tmp_path):
    out = tmp_path / "chairs"
    args = ["prepare", "--procedural", "1", "--out", str(out), "--views", "2", "--res", "8", "--quiet"]
    assert main(args) == 0
    obj = out / "chair_00000"
    ours = [out / ".index.json.k2j4x9_a.tmp", obj / "train" / ".r_000.png.abcdefgh.tmp",
            obj / ".manifest.json.0123abcd.tmp"]
    users = [out / ".chapter3.tex.tmp", obj / ".notes.txt.abcdefgh.tmp", out / "mine" / ".draft.md.abcdefgh.tmp"]
    for p in ours + users:
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text("x")
    assert main(args) == 0  # resumes (every object done): its stale temporaries go, nothing else
    assert not any(p.exists() for p in ours)
    assert all(p.read_text() == "x" for p in users)


# ----------------------------------------------------------------------------- 2. fit checkpoints at its cadence
def test_fit_checkpoints_on_its_own_cadence_when_logging_divides_it(tiny_scene, tmp_path):
    from anerf.config import fit_preset
    from anerf.train.checkpoints import load_checkpoint
    from anerf.train.fit import fit

    config = fit_preset("fast")
    config.rays_per_batch, config.eval_views, config.iters = 128, 1, 50
    config.log_every, config.checkpoint_every, config.eval_every = 1, 2, 1000  # no evaluation before the kill

    class Killed(Exception):
        pass

    def kill_after_step_3(rec):
        if rec["step"] == 3:
            raise Killed  # as a kill -9 after step 3: no checkpoint of the end, none of a signal

    with pytest.raises(Killed):
        fit(tiny_scene, tmp_path / "run", config, progress=False, on_log=kill_after_step_3, tensorboard=False)
    state = load_checkpoint(tmp_path / "run" / "checkpoints" / "latest.pt")
    assert state["step"] == 2


# ----------------------------------------------------------------------------- 3. one writer per run folder
_HOLD = textwrap.dedent("""
    import sys, time
    from anerf.train.run_lock import acquire_run_lock
    acquire_run_lock(sys.argv[1])
    print("locked", flush=True)
    time.sleep(120)
""")


@pytest.mark.parametrize("cmd", ["fit", "train"])
def test_a_second_writer_on_one_run_folder_is_refused_naming_the_pid(cmd, tiny_scene, tiny_chairs, tmp_path, capsys):
    run = tmp_path / "run"
    data = tiny_scene if cmd == "fit" else tiny_chairs
    extra = [*TINY_FIT, "--eval-every", "1"] if cmd == "fit" else TINY_TRAIN
    holder = subprocess.Popen([sys.executable, "-c", _HOLD, str(run)], stdout=subprocess.PIPE, text=True,
                              env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        assert holder.stdout.readline().strip() == "locked"
        assert main([cmd, str(data), "--out", str(run), "--iters", "1", "--no-tensorboard", *extra]) == 2
        err = capsys.readouterr().err
        assert f"PID {holder.pid}" in err and "in use by another run" in err and "Traceback" not in err
        assert sorted(p.name for p in run.iterdir()) == [".lock"]  # nothing written
    finally:
        holder.kill()
        holder.wait()
    # the holder died (kill -9): its lock went with it
    assert main([cmd, str(data), "--out", str(run), "--iters", "1", "--no-tensorboard", *extra]) == 0
    assert main([cmd, str(data), "--out", str(run), "--iters", "2", "--no-tensorboard", *extra]) == 0  # resumes
    steps = [r["step"] for r in _strict_lines(run / "metrics.jsonl") if r["step"] > 0]
    assert steps == [1, 2]  # every step once


# ----------------------------------------------------------------------------- 4b. non-finite runs stop
def test_a_diverging_fit_stops_and_keeps_its_last_finite_checkpoint(tiny_scene, tmp_path):
    cfg = tmp_path / "lr.yaml"
    cfg.write_text("lr: 1000000.0\nlog_every: 5\ncheckpoint_every: 5\neval_every: 5\n")
    run = tmp_path / "run"
    res = subprocess.run([sys.executable, "-m", "anerf.cli", "fit", str(tiny_scene), "--out", str(run), "--iters", "200",
                          "--config", str(cfg), "--no-tensorboard", *TINY_FIT], capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": str(REPO), "PYTHONWARNINGS": "ignore"}, timeout=300)
    assert res.returncode == 2, res.stderr
    assert "training diverged at step" in res.stderr and "lower lr" in res.stderr and "Traceback" not in res.stderr
    stopped = int(res.stderr.split("training diverged at step ")[1].split(":")[0])
    assert stopped < 200
    state = torch.load(run / "checkpoints" / "latest.pt", weights_only=True)
    assert 5 <= state["step"] < stopped and state["step"] % 5 == 0 and _finite_state(state)
    records = _strict_lines(run / "metrics.jsonl")  # strict JSON: test_ssim (NaN below 11 px) is null
    assert records and all(r["step"] < stopped for r in records)
    assert any("test_ssim" in r and r["test_ssim"] is None for r in records)
    # every logged number finite or null
    assert all(v is None or not isinstance(v, float) or math.isfinite(v) for r in records for v in r.values())


def test_a_diverging_gan_run_stops_and_keeps_its_last_finite_checkpoint(tiny_chairs, tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", str(tiny_chairs), "--out", str(run), "--iters", "200", "--no-tensorboard", *TINY_TRAIN,
                 "--set", "lr_g=10000.0", "--set", "lr_d=10000.0", "--set", "checkpoint_every=1"]) == 2
    err = capsys.readouterr().err
    # the loss or a gradient went non-finite (stopped before the step), or, with finite gradients whose
    # squares overflow Adam's second moments, the state to save (refused): either way the last finite state stays
    assert "training diverged at step" in err and ("lr_d / lr_g" in err or "lower the learning rates" in err), err
    stopped = int(err.split("training diverged at step ")[1].split(":")[0])
    assert 2 <= stopped < 200
    state = torch.load(run / "checkpoints" / "latest.pt", weights_only=True)
    assert state["step"] == stopped - 1 and _finite_state(state)
    assert all(r["step"] <= stopped for r in _strict_lines(run / "metrics.jsonl"))  # strict JSON


def test_the_finiteness_check_names_loss_and_gradient():
    from anerf.train.divergence import NonFiniteTraining, check_step_finite

    p = torch.nn.Parameter(torch.ones(3))
    p.grad = torch.tensor([1.0, 2.0, 3.0])
    check_step_finite(torch.tensor(0.5), [p], step=0, what="loss", settings="lr")  # finite: nothing
    with pytest.raises(NonFiniteTraining, match="at step 8: the loss is not finite"):
        check_step_finite(torch.tensor(float("nan")), [p], step=7, what="loss", settings="lr")
    p.grad = torch.tensor([1.0, float("inf"), 3.0])
    with pytest.raises(NonFiniteTraining, match="a gradient of the loss is not finite.*lower lr"):
        check_step_finite(torch.tensor(0.5), [p], step=0, what="loss", settings="lr")


def test_the_run_folder_never_saves_nan_weights(tmp_path):
    from anerf.config import fit_preset
    from anerf.train.divergence import NonFiniteTraining
    from anerf.train.run_folder import RunFolder

    folder = RunFolder(tmp_path / "run", "fit", lambda d: fit_preset("fast"), tensorboard=False)
    folder.save({"model": {"w": torch.ones(2)}, "step": 1, "best_psnr": -math.inf})  # -inf float: not a tensor
    good = (folder.checkpoints / "latest.pt").read_bytes()
    with pytest.raises(NonFiniteTraining, match="at step 2: .*model.w"):
        folder.save({"model": {"w": torch.tensor([1.0, float("nan")])}, "step": 2, "best_psnr": 0.0})
    assert (folder.checkpoints / "latest.pt").read_bytes() == good


_TWO_RANKS = textwrap.dedent("""
    import sys, torch
    from anerf.train import distributed as dd
    from anerf.train.divergence import NonFiniteTraining, check_step_finite
    info = dd.init_distributed("cpu")
    p = torch.nn.Parameter(torch.ones(2))
    p.grad = torch.ones(2)
    loss = torch.tensor(float("nan") if info.rank == 1 else 1.0)  # only rank 1 diverges
    try:
        check_step_finite(loss, [p], info, step=4, what="loss", settings="lr")
        outcome = "went on"
    except NonFiniteTraining:
        outcome = "stopped"
    open(sys.argv[1] + f".{info.rank}", "w").write(outcome)
    dd.shutdown_distributed(info)
""")


def test_every_rank_stops_when_one_rank_diverges(tmp_path):
    sys.path.insert(0, str(REPO / "tests" / "train"))
    from test_distributed import _torchrun

    script = _TWO_RANKS.replace("sys.argv[1]", repr(str(tmp_path / "outcome")))
    _torchrun(script, tmp_path)
    assert [(tmp_path / f"outcome.{r}").read_text() for r in (0, 1)] == ["stopped", "stopped"]


# ----------------------------------------------------------------------------- 5. eval --json writes reports only
def test_eval_json_never_writes_over_a_file_that_is_not_a_report(fit_run, tmp_path, capsys):
    run = _copy(fit_run, tmp_path)
    for victim in (run / "checkpoints" / "latest.pt", run / "config.json", tmp_path / "notes.json"):
        if not victim.exists():
            victim.write_text('{"my": "notes"}')
        before = victim.read_bytes()
        assert main(["eval", str(run), "--json", str(victim), "--n", "4"]) == 2
        err = capsys.readouterr().err
        assert "is not a report of anerf eval" in err and str(victim) in err
        assert victim.read_bytes() == before
    report = tmp_path / "report.json"
    assert main(["eval", str(run), "--json", str(report), "--n", "4"]) == 0
    assert main(["eval", str(run), "--json", str(report), "--n", "4"]) == 0  # a report: replaced
    assert json.loads(report.read_text())["kind"] == "fit"


# ----------------------------------------------------------------------------- 6. derived values, tiny images, flat meshes
def test_render_and_view_refuse_hand_edited_derived_values(fit_run, train_run, tmp_path, capsys):
    from anerf.viewer.sources import FittedSceneSource, GeneratorSource, ViewerError

    run = _copy(fit_run, tmp_path, "fit")
    meta = json.loads((run / "config.json").read_text())
    meta["derived"]["step_size"] *= 2.0
    meta["derived"]["pos_bands"] += 1
    (run / "config.json").write_text(json.dumps(meta))
    assert main(["render", str(run), "--orbit", "--frames", "1", "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert "derived.pos_bands" in err and "derived.step_size" in err and "Traceback" not in err
    assert not (tmp_path / "r").exists()
    with pytest.raises(ViewerError, match="derived.step_size"):
        FittedSceneSource(run)
    gan = _copy(train_run, tmp_path, "gan")
    meta = json.loads((gan / "config.json").read_text())
    meta["derived"]["fov_x"] *= 1.5
    (gan / "config.json").write_text(json.dumps(meta))
    with pytest.raises(ViewerError, match="derived.fov_x"):
        GeneratorSource(gan)
    # untouched copies load
    assert FittedSceneSource(fit_run).step == 2 and GeneratorSource(train_run).step == 2


def test_tiny_images_upsampled_for_training_are_named(tmp_path):
    from anerf.data.collections import UpsampledImages, load_collection

    folder = tmp_path / "faces"
    folder.mkdir()
    for k in range(4):
        Image.fromarray(np.full((1, 1, 3), 60 * k, np.uint8)).save(folder / f"{k}.png")
    with pytest.warns(UpsampledImages, match=r"1 x 1 pixels, upsampled to 32 x 32"):
        load_collection(folder, 32)
    import warnings

    big = tmp_path / "big"
    big.mkdir()
    for k in range(2):
        Image.fromarray(np.full((8, 8, 3), 60 * k, np.uint8)).save(big / f"{k}.png")
    with warnings.catch_warnings():
        warnings.simplefilter("error", UpsampledImages)
        load_collection(big, 8)  # the source size: no warning
        load_collection(big, 4)


def test_a_mesh_of_zero_area_faces_is_a_failed_object(tmp_path, capsys):
    flat = tmp_path / "flat.obj"
    flat.write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nv 3 0 0\nf 1 2 3\nf 2 3 4\n")  # collinear: extent 3, area 0
    out = tmp_path / "out"
    assert main(["prepare", "--meshes", str(flat), "--out", str(out), "--views", "2", "--res", "8", "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "FAILED flat" in err and "zero area" in err
    assert not list(out.rglob("*_mask.png"))  # no all-empty masks written


# ----------------------------------------------------------------------------- 11. unreadable checkpoints
@pytest.mark.parametrize("damage", ["empty", "truncated"])
def test_an_unreadable_latest_checkpoint_falls_back_to_best_or_is_named(damage, fit_run, tiny_scene, tmp_path, capsys):
    from anerf.train.checkpoints import CheckpointFallback
    from anerf.viewer.sources import FittedSceneSource, ViewerError

    run = _copy(fit_run, tmp_path)
    latest = run / "checkpoints" / "latest.pt"
    data = latest.read_bytes()
    latest.write_bytes(b"" if damage == "empty" else data[: len(data) // 2])
    # render and view: the intact best.pt, with a warning naming the bad file
    with pytest.warns(CheckpointFallback, match="latest.pt: unreadable checkpoint"):
        assert main(["render", str(run), "--orbit", "--frames", "1", "--checkpoint", "latest",
                     "--out", str(tmp_path / "r")]) == 0
    with pytest.warns(CheckpointFallback, match="latest.pt"):
        assert FittedSceneSource(run, checkpoint="latest").checkpoint.name == "best.pt"
    # resume: from best.pt (step 2), one more step
    with pytest.warns(CheckpointFallback, match="latest.pt"):
        assert main(["fit", str(tiny_scene), "--out", str(run), "--iters", "3", "--eval-every", "2",
                     "--no-tensorboard", *TINY_FIT]) == 0
    assert torch.load(latest, weights_only=True)["step"] == 3
    # nothing intact left: named, exit 2, and torch's advice to load with weights_only=False is not passed on
    for name in ("latest.pt", "best.pt"):
        (run / "checkpoints" / name).write_bytes(b"" if damage == "empty" else data[: len(data) // 2])
    capsys.readouterr()
    assert main(["fit", str(tiny_scene), "--out", str(run), "--iters", "4", "--eval-every", "2", "--no-tensorboard",
                 *TINY_FIT]) == 2
    assert main(["render", str(run), "--orbit", "--frames", "1", "--out", str(tmp_path / "r2")]) == 2
    err = capsys.readouterr().err
    assert "latest.pt: unreadable checkpoint" in err and "best.pt: unreadable checkpoint" in err
    assert "weights_only" not in err and "Traceback" not in err
    assert ("empty" if damage == "empty" else "truncated") in err
    with pytest.raises(ViewerError, match="unreadable checkpoint"):
        FittedSceneSource(run)


def test_a_checkpoint_holding_code_objects_is_named_without_torchs_advice(tmp_path):
    from anerf.train.checkpoints import UnreadableCheckpoint, load_checkpoint

    path = tmp_path / "evil.pt"
    torch.save({"step": 1, "payload": _Opaque()}, path)
    with pytest.raises(UnreadableCheckpoint) as info:
        load_checkpoint(path)
    assert "could run code" in str(info.value) and "weights_only" not in str(info.value)


class _Opaque:
    """A pickled object a weights-only load refuses."""


# ----------------------------------------------------------------------------- 12. outputs checked first
@pytest.mark.parametrize("cmd", ["fit", "train", "prepare", "render"])
def test_a_dangling_symlink_out_fails_first_with_a_named_error(cmd, tmp_path, capsys):
    link = tmp_path / "out"
    link.symlink_to(tmp_path / "nowhere" / "run")
    missing = tmp_path / "no_such_data"  # the outputs are checked before the data is looked at
    args = {"fit": ["fit", str(missing), "--out", str(link), "--quiet"],
            "train": ["train", str(missing), "--out", str(link), "--quiet"],
            "prepare": ["prepare", "--procedural", "1", "--out", str(link), "--quiet"],
            "render": ["render", str(missing), "--orbit", "--out", str(link)]}[cmd]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "symbolic link" in err and "does not exist" in err and str(link) in err, err
    assert "Errno" not in err and "Traceback" not in err
    assert link.is_symlink() and not (tmp_path / "nowhere").exists()


def test_an_out_inside_the_data_folder_is_refused(tiny_scene, tmp_path, capsys):
    scene = tmp_path / "scene"
    shutil.copytree(tiny_scene, scene)
    faces = tmp_path / "faces"
    faces.mkdir()
    for k in range(4):
        Image.fromarray(np.full((16, 16, 3), 60 * k, np.uint8)).save(faces / f"{k}.png")
    for cmd, data, out in (("fit", scene, scene / "run"), ("fit", scene / "transforms_train.json", scene / "runs" / "a"),
                           ("train", faces, faces / "run"), ("train", faces, faces)):
        before = _snapshot(data if data.is_dir() else data.parent)
        extra = TINY_FIT if cmd == "fit" else [*TINY_TRAIN, "--preset", "chairs-tiny-rgb"]
        assert main([cmd, str(data), "--out", str(out), "--iters", "1", *extra]) == 2, (cmd, out)
        err = capsys.readouterr().err
        assert "inside the data folder" in err, err
        assert _snapshot(data if data.is_dir() else data.parent) == before
