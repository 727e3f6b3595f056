"""Progress in a log file (anerf.progress): plain lines every few seconds, not tqdm's carriage returns;
a tqdm bar on a terminal. Checked on the helper with a fake clock and on ``anerf prepare / fit / train``
run as subprocesses whose stderr is a file."""

from __future__ import annotations

import io
import os
import subprocess
import sys
from pathlib import Path

from anerf.progress import ProgressLines, progress_bar

REPO = Path(__file__).resolve().parents[1]


class _Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_lines_at_most_every_interval_then_one_at_the_end():
    clock, out = _Clock(), io.StringIO()
    bar = ProgressLines(total=100, desc="fit", unit="it", interval=5.0, file=out, clock=clock)
    for _ in range(12):  # one step a second for 12 s
        clock.t += 1.0
        bar.update(1)
        bar.set_postfix(psnr="22.10")
    bar.close()
    bar.close()  # twice: nothing more
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue()
    assert lines == ["fit: 0/100 it (0%), 0:00 elapsed",
                     "fit: 5/100 it (5%), 0:05 elapsed, 1.00 it/s, 1:35 left, psnr=22.10",
                     "fit: 10/100 it (10%), 0:10 elapsed, 1.00 it/s, 1:30 left, psnr=22.10",
                     "fit: 12/100 it (12%), 0:12 elapsed, 1.00 it/s, 1:28 left, psnr=22.10"]


def test_unknown_total_resumed_count_slow_steps_and_iteration():
    clock, out = _Clock(), io.StringIO()
    bar = ProgressLines(total=None, initial=40, desc="train", interval=0.0, file=out, clock=clock)
    clock.t = 4.0
    bar.update(2)
    bar.close()
    assert out.getvalue().splitlines()[-1] == "train: 42 it, 0:04 elapsed, 2.00 s/it"  # the rate of this call's steps
    out = io.StringIO()
    items = list(ProgressLines(["a", "b", "c"], desc="objects", unit="obj", interval=60.0, file=out, clock=_Clock()))
    assert items == ["a", "b", "c"]
    assert out.getvalue().splitlines() == ["objects: 0/3 obj (0%), 0:00 elapsed", "objects: 3/3 obj (100%), 0:00 elapsed"]


def test_a_terminal_gets_tqdm_a_file_gets_lines(tmp_path):
    from tqdm import tqdm

    class Tty(io.StringIO):
        def isatty(self):
            return True

    assert isinstance(progress_bar(total=3, file=Tty()), tqdm)
    with (tmp_path / "log").open("w") as fh:
        assert isinstance(progress_bar(total=3, file=fh), ProgressLines)
    assert isinstance(progress_bar(total=3, file=io.StringIO()), ProgressLines)


def _run_logged(args, cwd: Path, log: Path) -> str:
    env = {**os.environ, "PYTHONWARNINGS": "ignore", "PYTHONPATH": str(REPO), "ANERF_PROGRESS_SECONDS": "0",
           "OMP_NUM_THREADS": "1"}
    with log.open("w") as fh:
        res = subprocess.run([sys.executable, "-m", "anerf.cli", *map(str, args)], cwd=cwd, env=env,
                             stdout=subprocess.PIPE, stderr=fh, text=True, timeout=600)
    text = log.read_text()
    assert res.returncode == 0, text
    assert "\r" not in text  # no tqdm frames
    return text


def test_prepare_fit_and_train_write_progress_lines_into_a_log_file(tmp_path):
    data = tmp_path / "chairs"
    text = _run_logged(["prepare", "--procedural", "2", "--views", "3", "--res", "8", "--out", data], tmp_path,
                       tmp_path / "prepare.log")
    assert "objects: 2/2 obj (100%)" in text, text
    scene = data / sorted(p.name for p in data.iterdir() if (p / "transforms.json").is_file())[0]
    text = _run_logged(["fit", scene, "--out", tmp_path / "fit", "--iters", "3", "--eval-every", "3", "--preset",
                        "fast", "--rays", "64", "--eval-views", "1", "--no-tensorboard"], tmp_path, tmp_path / "fit.log")
    lines = [ln for ln in text.splitlines() if ln.startswith("fit: ")]
    # interval 0: a line at every step, and the last with the postfix set after it
    assert [ln.split(" ")[1] for ln in lines] == ["0/3", "1/3", "2/3", "3/3", "3/3"], text
    assert "psnr=" in lines[-1]
    text = _run_logged(["train", data, "--out", tmp_path / "gan", "--iters", "2", "--preset", "chairs-tiny-mlp",
                        "--resolution", "8", "--batch-size", "2", "--eval-every", "0", "--set", "field.width=8",
                        "--set", "field.depth=1", "--set", "num_samples=4", "--set", "disc_channels=4",
                        "--set", "disc_max_channels=8", "--no-tensorboard"], tmp_path, tmp_path / "train.log")
    assert "train: 2/2 it (100%)" in text, text
