"""Two processes (torchrun, gloo on loopback) give the single-process result for the same global batch."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import textwrap

import pytest
import torch

from test_adversarial import _folder, _tiny  # same folder (pytest puts it on sys.path)

from anerf.train.adversarial import train
from anerf.train.gan_run import load_run


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# A gloo rank that aborts in C++ thread teardown (std::terminate on a joinable thread, exit -6) although the
# process group is destroyed at exit (anerf.train.distributed): seen in the 2-rank resume test before the destroy
# at exit, and once since in a CI run of the baselines' test, which then passed 6 times of 6 alone
# (pytorch/pytorch#190489 has the same message without a destroy; #179291, an atexit destroy like ours, was
# abandoned as incomplete)
_TEARDOWN_ABORT = "terminate called without an active exception"


def _torchrun(script: str, tmp_path, nproc: int = 2, timeout: float = 240.0, fresh=None) -> None:
    """Run ``script`` under torchrun; ``fresh``: the run folder the job writes from scratch, so a job hit by the
    teardown abort above can run once more in a clean folder (a second failure of any kind fails the test)."""
    import shutil

    path = tmp_path / "job.py"
    path.write_text(script)
    here = os.path.dirname(os.path.abspath(__file__))
    root = os.path.dirname(os.path.dirname(here))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": os.pathsep.join([root, here, os.path.dirname(here)])}
    for attempt in range(2 if fresh is not None else 1):
        cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", str(nproc), "--master_addr",
               "127.0.0.1", "--master_port", str(_free_port()), str(path)]
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
        if proc.returncode == 0 or _TEARDOWN_ABORT not in proc.stderr or attempt == 1:
            break
        shutil.rmtree(fresh, ignore_errors=True)
    assert proc.returncode == 0, proc.stderr[-4000:]


CONFIG = dict(iters=3, perturb=False, density_noise=0.0, batch_size=4, eval_every=0, sample_every=100,
              checkpoint_every=100)


def _one_and_two_ranks(data, tmp_path, factory: str, module: str, kwargs: dict) -> tuple[list[dict], list[dict]]:
    """Train ``module.factory(**kwargs)`` in this process (``single``) and under torchrun with 2 ranks
    (``multi``); returns both metrics logs."""
    import importlib

    torch.set_num_threads(1)
    train(data, tmp_path / "single", getattr(importlib.import_module(module), factory)(**kwargs), progress=False)
    _torchrun(textwrap.dedent(f"""
        import torch
        from {module} import {factory}
        from anerf.train.adversarial import train
        torch.set_num_threads(1)
        train({str(data)!r}, {str(tmp_path / 'multi')!r}, {factory}(**{kwargs!r}), progress=False)
    """), tmp_path, fresh=tmp_path / "multi")
    return [[json.loads(x) for x in (tmp_path / run / "metrics.jsonl").read_text().splitlines()]
            for run in ("single", "multi")]


def _assert_same_losses_and_weights(one: list[dict], two: list[dict], tmp_path, keys, modules=("G", "D")) -> None:
    assert [r["step"] for r in one] == [r["step"] for r in two] == [1, 2, 3]
    for a, b in zip(one, two):
        for key in keys:
            assert b[key] == pytest.approx(a[key], rel=1e-4, abs=1e-6), key
    ra, _ = load_run(tmp_path / "single")
    rb, _ = load_run(tmp_path / "multi")  # written by 2 ranks, loaded in 1
    for module in modules:
        for (name, p1), (_, p2) in zip(getattr(ra, module).state_dict().items(),
                                       getattr(rb, module).state_dict().items()):
            torch.testing.assert_close(p2, p1, rtol=1e-4, atol=1e-5, msg=name)


def test_gan_two_ranks_match_one(tmp_path):
    data = _folder(tmp_path / "imgs", n=8)
    one, two = _one_and_two_ranks(data, tmp_path, "_tiny", "test_adversarial", CONFIG)
    assert all(r["world_size"] == 2 for r in two)
    _assert_same_losses_and_weights(one, two, tmp_path, ("last_d_loss", "last_g_loss", "r1"))


def test_fit_two_ranks_match_one(tmp_path):
    from anerf.config import fit_preset
    from anerf.data.prepare import MeshSource, PrepareOptions, prepare_object
    from anerf.train.fit import fit

    data = tmp_path / "chair"
    prepare_object(MeshSource("chair", chair_seed=3), data,
                   PrepareOptions(views=8, resolution=16, sampler="hemisphere", split=(0.75, 0.0, 0.25)))

    def config():
        cfg = fit_preset("fast")
        cfg.iters, cfg.rays_per_batch, cfg.eval_every, cfg.log_every = 4, 128, 4, 1
        cfg.perturb, cfg.final_renders, cfg.field.view_dependent = False, False, True
        cfg.occupancy.warmup_steps = 2
        return cfg

    torch.set_num_threads(1)
    fit(data, tmp_path / "single", config(), progress=False)
    _torchrun(textwrap.dedent(f"""
        import torch
        from anerf.config import fit_preset
        from anerf.train.fit import fit
        torch.set_num_threads(1)
        cfg = fit_preset("fast")
        cfg.iters, cfg.rays_per_batch, cfg.eval_every, cfg.log_every = 4, 128, 4, 1
        cfg.perturb, cfg.final_renders, cfg.field.view_dependent = False, False, True
        cfg.occupancy.warmup_steps = 2
        fit({str(data)!r}, {str(tmp_path / 'multi')!r}, cfg, progress=False)
    """), tmp_path, fresh=tmp_path / "multi")
    one = [json.loads(x) for x in (tmp_path / "single" / "metrics.jsonl").read_text().splitlines()]
    two = [json.loads(x) for x in (tmp_path / "multi" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in one] == [r["step"] for r in two] == [1, 2, 3, 4]
    assert two[-1]["world_size"] == 2
    assert two[-1]["test_psnr"] == pytest.approx(one[-1]["test_psnr"], abs=1e-3)
    from anerf.train.run_folder import EVENT_FILE_GLOB, tensorboard_available

    if tensorboard_available():  # only rank 0 writes TensorBoard events (one file, one process)
        assert len(list((tmp_path / "multi").glob(EVENT_FILE_GLOB))) == 1
    a = torch.load(tmp_path / "single" / "checkpoints" / "latest.pt", weights_only=False)["model"]
    b = torch.load(tmp_path / "multi" / "checkpoints" / "latest.pt", weights_only=False)["model"]
    for name in a:
        if a[name].is_floating_point():
            torch.testing.assert_close(b[name], a[name], rtol=1e-4, atol=1e-5, msg=name)
        else:
            assert torch.equal(a[name], b[name]), name


def test_gan_run_of_one_process_resumes_on_two(tmp_path):
    """The other direction: a checkpoint written by one process continues under torchrun with 2
    ranks as the uninterrupted single-process run does."""
    data = _folder(tmp_path / "imgs", n=8)
    longer = {**CONFIG, "iters": 5}
    torch.set_num_threads(1)
    train(data, tmp_path / "one", _tiny(**longer), progress=False)
    train(data, tmp_path / "two", _tiny(**longer), progress=False, max_steps=3)  # stops with a checkpoint
    _torchrun(textwrap.dedent(f"""
        import torch
        from test_adversarial import _tiny
        from anerf.train.adversarial import train
        torch.set_num_threads(1)
        train({str(data)!r}, {str(tmp_path / 'two')!r}, _tiny(**{longer!r}), progress=False)
    """), tmp_path)
    one = {r["step"]: r for r in map(json.loads, (tmp_path / "one" / "metrics.jsonl").read_text().splitlines())}
    two = {r["step"]: r for r in map(json.loads, (tmp_path / "two" / "metrics.jsonl").read_text().splitlines())}
    assert two[5]["world_size"] == 2 and two[3]["world_size"] == 1
    for s in (4, 5):
        for key in ("last_d_loss", "last_g_loss"):
            assert two[s][key] == pytest.approx(one[s][key], rel=1e-4, abs=1e-6), (s, key)


def test_triplane_two_ranks_match_one(tmp_path):
    """The tri-plane recipe (full frames, the data's poses, priors) under torchrun equals one process."""
    from anerf.data.prepare import PrepareOptions, procedural_sources
    from anerf.data.prepare_collection import prepare_collection

    data = tmp_path / "chairs"
    prepare_collection(procedural_sources(2), data, PrepareOptions(
        views=4, resolution=16, sampler="chairs3d", sampler_options={"radius": 2.5, "mode": "continuous"}),
        show_progress=False)
    overrides = dict(perturb=False, density_noise=0.0, iters=3, eval_every=0, batch_size=4)
    one, two = _one_and_two_ranks(data, tmp_path, "tiny_triplane", "tiny_configs", overrides)
    _assert_same_losses_and_weights(one, two, tmp_path, ("last_d_loss", "last_g_loss"), modules=("G",))
