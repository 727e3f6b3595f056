"""Inputs that must not slip through the ``anerf`` command line: nonsense numbers (exit 2, the flag named),
strict JSON on stdout, named errors for broken data files, prepare workers that die with their parent."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from anerf.cli import main

REPO = Path(__file__).resolve().parents[1]


def _env():
    return {**os.environ, "PYTHONWARNINGS": "ignore", "PYTHONPATH": str(REPO)}


@pytest.mark.parametrize("argv,flag", [
    (["fit", "D", "--out", "R", "--minutes", "-1"], "--minutes"),
    (["fit", "D", "--out", "R", "--minutes", "nan"], "--minutes"),
    (["fit", "D", "--out", "R", "--iters", "0"], "--iters"),
    (["fit", "D", "--out", "R", "--rays", "0"], "--rays"),
    (["fit", "D", "--out", "R", "--downscale", "0"], "--downscale"),
    (["fit", "D", "--out", "R", "--eval-every", "0"], "--eval-every"),
    (["train", "D", "--out", "R", "--batch-size", "0"], "--batch-size"),
    (["train", "D", "--out", "R", "--minutes", "inf"], "--minutes"),
    (["train", "D", "--out", "R", "--iters", "-5"], "--iters"),
    (["view-poses", "--sampler", "sphere", "--views", "0", "--out", "p.png"], "--views"),
    (["view-poses", "--sampler", "sphere", "--fov", "180", "--out", "p.png"], "--fov"),
    (["view-poses", "--sampler", "sphere", "--radius", "-2", "--out", "p.png"], "--radius"),
    (["prepare", "--procedural", "0", "--out", "X"], "--procedural"),
    (["prepare", "--procedural", "2", "--views", "0", "--out", "X"], "--views"),
    (["prepare", "--procedural", "2", "--workers", "0", "--out", "X"], "--workers"),
    (["render", "R", "--orbit", "--frames", "0", "--out", "X"], "--frames"),
    (["sample", "R", "--n", "0", "--out", "X"], "--n"),
    (["eval", "R", "--n", "1"], "--n"),
    (["check-multiview", "D", "--pairs", "0"], "--pairs"),
])
def test_nonsense_numbers_exit_2_naming_the_flag(argv, flag, tmp_path, capsys):
    os.chdir(tmp_path)
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {flag}" in err and "Traceback" not in err
    assert not any(tmp_path.iterdir())  # nothing written


def test_cli_rejects_in_a_real_process_with_status_2(tmp_path):
    res = subprocess.run([sys.executable, "-m", "anerf.cli", "view-poses", "--sampler", "sphere", "--views", "0",
                          "--out", "p.png"], cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=300)
    assert res.returncode == 2 and "argument --views" in res.stderr and not (tmp_path / "p.png").exists()


def test_view_poses_json_is_strict(tmp_path, capsys):
    assert main(["view-poses", "--sampler", "sphere", "--views", "1", "--out", str(tmp_path / "p.png")]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    json.loads(line, parse_constant=lambda name: pytest.fail(f"{name} in printed JSON"))


@pytest.fixture(scope="module")
def chair(tmp_path_factory):
    from anerf.data.prepare import MeshSource, PrepareOptions, prepare_object

    out = tmp_path_factory.mktemp("chair") / "c"
    prepare_object(MeshSource("chair", chair_seed=2), out,
                   PrepareOptions(views=4, resolution=8, sampler="hemisphere", split=(0.5, 0.0, 0.5)))
    return out


def test_fit_with_all_images_missing_names_them(chair, tmp_path, capsys):
    import shutil

    data = tmp_path / "noimages"
    shutil.copytree(chair, data)
    for p in data.rglob("r_*.png"):
        if not p.name.endswith(("_mask.png", "_depth.png")):
            p.unlink()
    assert main(["fit", str(data), "--out", str(tmp_path / "run"), "--iters", "1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "transforms_train.json" in err and "has its image file" in err and "NaN" not in err
    assert not (tmp_path / "run").exists()  # checked before anything was written


def test_garbage_npy_files_are_named(chair, tmp_path, capsys):
    import shutil

    llff = tmp_path / "llff"
    llff.mkdir()
    (llff / "poses_bounds.npy").write_bytes(os.urandom(256))
    assert main(["fit", str(llff), "--out", str(tmp_path / "run"), "--iters", "1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "poses_bounds.npy" in err and "not a .npy file" in err and "pickled" not in err

    data = tmp_path / "baddepth"
    shutil.copytree(chair, data)
    depth = sorted((data / "train").glob("*_depth.npy"))[0]
    depth.write_bytes(b"\x00garbage" * 20)
    assert main(["check-multiview", str(data), "--pairs", "2"]) == 2
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert depth.name in report["error"] and "pickled" not in report["error"]


def test_a_png_renamed_stl_is_named(chair, tmp_path, capsys):
    fake = tmp_path / "chair.stl"
    fake.write_bytes(next(chair.rglob("r_000.png")).read_bytes())
    assert main(["view-poses", "--sampler", "sphere", "--views", "4", "--mesh", str(fake),
                 "--out", str(tmp_path / "p.png")]) == 2
    err = capsys.readouterr().err
    assert "chair.stl" in err and "PNG image" in err and "charset_normalizer" not in err
    assert main(["prepare", "--meshes", str(fake), "--out", str(tmp_path / "ds"), "--views", "2", "--res", "8",
                 "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "PNG image" in err and "charset_normalizer" not in err


def _children(pid: int) -> list[int]:
    """Processes whose parent is ``pid`` (Linux /proc)."""
    kids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                kids.append(int(d.name))
    return kids


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="needs Linux /proc")
def test_prepare_workers_die_with_their_parent(tmp_path):
    out = tmp_path / "ds"
    cmd = [sys.executable, "-m", "anerf.cli", "prepare", "--procedural", "200", "--out", str(out), "--views", "40",
           "--res", "64", "--workers", "2", "--quiet"]  # minutes of work: killed long before the end
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    kids: list[int] = []
    try:
        t0 = time.time()
        while len(_children(proc.pid)) < 3 and time.time() - t0 < 120:  # 2 workers + the resource tracker
            time.sleep(0.2)
        while not list(out.glob("*/train/r_*.png")) and time.time() - t0 < 120:  # rendering has begun
            time.sleep(0.2)
        kids = _children(proc.pid)
        assert len(kids) >= 2 and proc.poll() is None, "the workers did not start"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        t1 = time.time()
        while any(_alive(k) for k in kids) and time.time() - t1 < 30:
            time.sleep(0.2)
        assert not any(_alive(k) for k in kids), "workers (or the resource tracker) outlived their parent"
    finally:
        if proc.poll() is None:
            proc.kill()
        for k in kids:
            if _alive(k):
                os.kill(k, signal.SIGKILL)


def test_prepare_resume_removes_stale_temporaries(tmp_path):
    args = ["prepare", "--procedural", "2", "--out", str(tmp_path / "ds"), "--views", "2", "--res", "8", "--quiet"]
    assert main(args) == 0
    stale = [tmp_path / "ds" / "chair_00000" / "train" / ".r_000.png.zzzz1234.tmp",
             tmp_path / "ds" / ".index.json.abcd1234.tmp"]
    for p in stale:
        p.write_bytes(b"half a file")  # what a kill -9 mid-write leaves
    assert main(args) == 0
    assert not any(p.exists() for p in stale) and not list((tmp_path / "ds").rglob(".*.tmp"))


def test_prepare_with_few_views_writes_no_empty_split(tmp_path, capsys):
    ds = tmp_path / "ds"
    assert main(["prepare", "--procedural", "1", "--views", "2", "--res", "8", "--out", str(ds), "--quiet"]) == 0
    obj = ds / "chair_00000"
    assert (obj / "transforms_train.json").is_file()
    for split in obj.glob("transforms*.json"):  # 2 views at 0.8 / 0.1 / 0.1: no split file without frames
        assert json.loads(split.read_text())["frames"], split.name
    assert main(["view-poses", str(ds), "--out", str(tmp_path / "p.png")]) == 0
    assert main(["fit", str(obj), "--preset", "fast", "--out", str(tmp_path / "run"), "--iters", "1",
                 "--rays", "64", "--quiet"]) == 0
    assert "error" not in capsys.readouterr().err


@pytest.mark.parametrize("override", ["batch_size=0", "iters=0", "lr_g=nan", "minutes=-1", "eval_every=-1"])
def test_train_set_overrides_are_checked_too(override, tmp_path, capsys):
    assert main(["train", str(tmp_path / "D"), "--out", str(tmp_path / "R"), "--set", override, "--quiet"]) == 2
    err = capsys.readouterr().err
    assert override.split("=")[0] in err and "Traceback" not in err and not (tmp_path / "R").exists()
