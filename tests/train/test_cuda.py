"""Both trainers on a GPU (skipped without CUDA): the same code path as on the CPU, with the
generators on the CPU, so a seed gives the same batches on any device and checkpoints load on
a CPU-only machine."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from anerf.data.prepare import MeshSource, PrepareOptions, prepare_object
from anerf.train.adversarial import train
from anerf.train.gan_run import load_run
from anerf.train.fit import fit

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")


def test_fit_on_cuda_matches_the_cpu_run_and_checkpoints_load_on_cpu(tmp_path):
    from test_fit import _tiny_config

    data = tmp_path / "chair"
    prepare_object(MeshSource("chair", chair_seed=3), data,
                   PrepareOptions(views=12, resolution=16, sampler="hemisphere", split=(0.75, 0.0, 0.25)))
    cfg = _tiny_config(10)
    cfg.adversarial_weight = 0.01
    gpu = fit(data, tmp_path / "gpu", cfg, progress=False, device="cuda")
    cpu = fit(data, tmp_path / "cpu", cfg, progress=False)
    assert gpu["step"] == cpu["step"] == 10
    assert abs(gpu["test_psnr"] - cpu["test_psnr"]) < 0.5  # same batches; float differences only
    state = torch.load(tmp_path / "gpu" / "checkpoints" / "latest.pt", map_location="cpu", weights_only=False)
    assert all(t.device.type == "cpu" for t in state["model"].values())


def test_adversarial_training_on_cuda(tmp_path):
    from test_adversarial import _folder, _tiny

    data = _folder(tmp_path / "imgs")
    out = train(data, tmp_path / "run", _tiny(), progress=False, feature_space="pixels", device="cuda")
    assert out["step"] == 6
    recs = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert all(np.isfinite(r["d_loss"]) for r in recs if "d_loss" in r)
    run, _ = load_run(tmp_path / "run")  # CPU
    assert next(run.G_ema.parameters()).device.type == "cpu"
