"""Shape metrics of a GAN run: the curve during training and ``anerf eval --json``'s ``"shape"``."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from anerf.train.adversarial import train

SHAPE_KEYS = ("cov", "mmd", "nna", "real_cov", "real_mmd", "real_nna", "n_generated", "n_real", "resolution",
              "seconds")


@pytest.fixture(scope="module")
def chairs(tmp_path_factory):
    from tiny_data import prepare_posed_chairs

    return prepare_posed_chairs(tmp_path_factory.mktemp("chairs"), objects=4, views=3, resolution=16)


def _tiny_triplane(**kw):
    from tiny_configs import tiny_chairs_tiny

    return tiny_chairs_tiny(**{**dict(eval_every=2, eval_samples=4, eval_shapes=4, eval_shape_resolution=16), **kw})


@pytest.fixture(scope="module")
def run(chairs, tmp_path_factory):
    out = tmp_path_factory.mktemp("shape_run") / "run"
    train(chairs, out, _tiny_triplane(), progress=False, feature_space="pixels")
    return out


def test_training_logs_the_shape_curve(run):
    recs = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    evals = [r for r in recs if "kid" in r]
    assert [r["step"] for r in evals] == [0, 2]
    for r in evals:
        assert 0.0 < r["shape_cov"] <= 1.0 and r["shape_mmd"] > 0.0 and 0.0 <= r["shape_nna"] <= 1.0
        assert r["shape_empty"] == 0.0 and r["shape_seconds"] > 0.0
        # the real halves (2 against 2 chairs) are the same at every evaluation
        assert (r["shape_real_cov"], r["shape_real_mmd"], r["shape_real_nna"]) == (
            evals[0]["shape_real_cov"], evals[0]["shape_real_mmd"], evals[0]["shape_real_nna"])
    # a ball against chairs, from its first step: far from the chairs, against chairs among themselves
    assert evals[0]["shape_mmd"] > evals[0]["shape_real_mmd"]


def test_eval_json_has_the_shape_report(run, tmp_path, capsys):
    from anerf.cli import main

    out = tmp_path / "report.json"
    assert main(["eval", str(run), "--n", "4", "--features", "pixels", "--shapes", "4", "--shape-resolution", "16",
                 "--json", str(out)]) == 0
    shape = json.loads(out.read_text())["shape"]
    for key in SHAPE_KEYS:
        assert key in shape, key
    assert shape["n_generated"] == shape["n_real"] == 4 and shape["resolution"] == 16
    assert 0.0 < shape["cov"] <= 1.0 and np.isfinite(shape["mmd"]) and 0.0 <= shape["nna"] <= 1.0
    assert shape["seconds"] > 0.0 and shape["n_empty"] == 0 and shape["points"] == 2048
    capsys.readouterr()


def test_the_shape_report_says_why_the_shapes_are_missing(run, chairs, tmp_path):
    from anerf.data.collections import load_collection
    from anerf.eval.generator_shapes import generator_shape_metrics
    from anerf.train.gan_run import load_run

    G = load_run(run)[0].G_ema.eval()
    # a collection prepared before the meshes' normalisation was recorded: no real shapes
    old = tmp_path / "old"
    shutil.copytree(chairs, old)
    for manifest in old.glob("*/manifest.json"):
        record = json.loads(manifest.read_text())
        del record["normalisation"]
        manifest.write_text(json.dumps(record))
    report = generator_shape_metrics(G, load_collection(old, 16), n=4, resolution=16)
    assert set(report) == {"skipped"}
    assert "0 real meshes could be rebuilt" in report["skipped"]
    assert "manifest records no mesh normalisation" in report["skipped"]
