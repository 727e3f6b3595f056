"""TensorBoard event files of ``anerf fit`` / ``anerf train`` (anerf.train.run_folder), read back with
tensorboard's own EventAccumulator: scalars at every log step, pictures at every evaluation, none with
``--no-tensorboard``, and a resumed run shows every step once (purge_step)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from anerf.cli import main
from anerf.train import run_folder
from anerf.train.run_folder import EVENT_FILE_GLOB, RunFolder
from tiny_cli import TINY_FIT, TINY_TRAIN

needs_tensorboard = pytest.mark.skipif(not run_folder.tensorboard_available(),
                                       reason="the tensorboard package is not installed (pip install "
                                              "'anerf[tensorboard]'): no event files to read back")


@pytest.fixture()
def scene(tiny_scene):
    return tiny_scene


@pytest.fixture()
def chairs(tiny_chairs):
    return tiny_chairs


def _events(run: Path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run), size_guidance={"scalars": 0, "images": 0})
    acc.Reload()
    return acc


def _steps(acc, tag: str) -> list[int]:
    return [e.step for e in acc.Scalars(tag)]


@needs_tensorboard
def test_fit_writes_scalars_and_test_renders(scene, tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["fit", str(scene), "--out", str(run), "--iters", "2", "--eval-every", "2", *TINY_FIT]) == 0
    files = list(run.glob(EVENT_FILE_GLOB))
    assert len(files) == 1, files  # beside metrics.jsonl, not in a sub-folder
    acc = _events(run)
    tags = acc.Tags()
    for tag in ("train_loss", "train_psnr", "rays_per_s", "lr", "test_psnr"):
        assert tag in tags["scalars"], (tag, tags["scalars"])
    assert "test_ssim" not in tags["scalars"]  # NaN below 11 px: left out, not written as NaN
    assert _steps(acc, "test_psnr") == [2]
    images = acc.Images("test_renders")
    assert [im.step for im in images] == [2]
    # one test view rendered above its target: 2 rows of 10 px with a 2 px gap
    assert (images[0].width, images[0].height) == (10, 22)
    # a rerun with a larger budget appends: every step once
    assert main(["fit", str(scene), "--out", str(run), "--iters", "4", "--eval-every", "2", *TINY_FIT]) == 0
    acc = _events(run)
    assert _steps(acc, "test_psnr") == [2, 4]
    assert [im.step for im in acc.Images("test_renders")] == [2, 4]


@needs_tensorboard
def test_train_writes_scalars_and_the_sample_grid(chairs, tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", str(chairs), "--out", str(run), "--iters", "2", *TINY_TRAIN]) == 0
    acc = _events(run)
    tags = acc.Tags()
    for tag in ("d_loss", "g_loss", "it_per_s", "ema_decay"):
        assert _steps(acc, tag) == [1, 2], tag  # log_every=1
    assert "planned_images" not in tags["scalars"] or all(e.value == e.value for e in acc.Scalars("planned_images"))
    assert [im.step for im in acc.Images("samples")] == [2]  # the final grid, once (it is drawn twice)


@needs_tensorboard
def test_no_tensorboard_writes_no_event_files(scene, chairs, tmp_path, capsys):
    assert main(["fit", str(scene), "--out", str(tmp_path / "fit"), "--iters", "2", "--eval-every", "2",
                 "--no-tensorboard", *TINY_FIT]) == 0
    assert main(["train", str(chairs), "--out", str(tmp_path / "gan"), "--iters", "1", "--no-tensorboard",
                 *TINY_TRAIN]) == 0
    for name in ("fit", "gan"):
        assert (tmp_path / name / "metrics.jsonl").is_file()
        assert not list((tmp_path / name).rglob(EVENT_FILE_GLOB)), name


def test_without_the_package_off_by_default_and_asked_for_an_error(scene, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(run_folder, "tensorboard_available", lambda: False)
    run = tmp_path / "run"
    assert main(["fit", str(scene), "--out", str(run), "--iters", "1", "--eval-every", "1", *TINY_FIT]) == 0
    assert (run / "metrics.jsonl").is_file() and not list(run.glob(EVENT_FILE_GLOB))
    other = tmp_path / "other"
    assert main(["fit", str(scene), "--out", str(other), "--iters", "1", "--tensorboard", *TINY_FIT]) == 2
    assert "tensorboard package is not installed" in capsys.readouterr().err
    assert not other.exists()  # refused before any work


@needs_tensorboard
def test_resume_purges_the_steps_after_the_checkpoint(tmp_path):
    """A run killed after its checkpoint logged steps 4, 5 again after resuming: TensorBoard shows
    each step once, with the resumed run's values (metrics.jsonl is cut back the same way)."""
    run = tmp_path / "run"

    def folder():
        f = RunFolder(run, "fit", lambda d: None)
        f.start({"config": {}})
        return f, f.resume()

    f, state = folder()
    assert state is None
    for step in range(1, 6):
        f.log({"step": step, "loss": float(step)})
        f.log_image("picture", torch.full((4, 4, 3), step / 10).numpy(), step)
        if step == 3:
            f.save({"step": 3})
    f._writer.flush()  # killed here: no close
    f, state = folder()
    assert state["step"] == 3
    for step in (4, 5):
        f.log({"step": step, "loss": 10.0 * step})
        f.log_image("picture", torch.zeros(4, 4, 3).numpy(), step)
    f.close()
    acc = _events(run)
    assert [(e.step, e.value) for e in acc.Scalars("loss")] == [(1, 1.0), (2, 2.0), (3, 3.0), (4, 40.0), (5, 50.0)]
    assert [im.step for im in acc.Images("picture")] == [1, 2, 3, 4, 5]
    assert len(list(run.glob(EVENT_FILE_GLOB))) == 2
