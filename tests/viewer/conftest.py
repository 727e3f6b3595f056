"""Run folders of the viewer tests: a 2-step fit of ``tiny_scene`` and a 2-step GAN on ``tiny_chairs``."""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import pytest


def _quiet_main(argv: list[str]) -> None:
    from anerf.cli import main

    with contextlib.redirect_stdout(io.StringIO()):
        assert main(argv) == 0


@pytest.fixture(scope="session")
def tiny_fit_run(tiny_scene, tmp_path_factory) -> Path:
    from tiny_cli import TINY_FIT

    out = tmp_path_factory.mktemp("viewer_fit") / "run"
    _quiet_main(["fit", str(tiny_scene), "--out", str(out), "--iters", "2", *TINY_FIT])
    return out


@pytest.fixture(scope="session")
def tiny_gan_run(tiny_chairs, tmp_path_factory) -> Path:
    from tiny_cli import TINY_TRAIN

    out = tmp_path_factory.mktemp("viewer_gan") / "run"
    _quiet_main(["train", str(tiny_chairs), "--out", str(out), "--iters", "2", *TINY_TRAIN])
    return out
