"""tools/reproduce.py's tables from a results.json (``--tables-only``): both collections, the data's own row,
the paper's claims computed from the rows (percentages against hand-computed values)."""

from __future__ import annotations

import csv
import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _tool():
    spec = importlib.util.spec_from_file_location("reproduce_tool", ROOT / "tools" / "reproduce.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _row(name: str, collection: str, fid: float, epoch_s: float, peak: float, **extra) -> dict:
    return {"name": name, "collection": collection, "what": name, "date": "2026-12-24", "budget_minutes": 10.0,
            "steps": 100, "s_per_it": epoch_s / 160, "epoch_s": epoch_s, "peak_mb": peak, "fid": fid, "kid": 0.01,
            "kid_std": 0.001, "mmd": 0.1, "precision": 0.5, "recall": 0.2, "kid_curve": [], "n_images": 1280,
            "batch": 8, **extra}


def test_tables_of_both_collections_with_the_reference_and_claims(tmp_path):
    tool = _tool()
    rows = [_row("anerf-triplane", "procedural", 0.5, 50.0, 800.0, chairs_fid=20.0, shape_cov=0.3),
            _row("hologan", "procedural", 1.0, 100.0, 500.0, chairs_fid=40.0),
            _row("platonicgan", "procedural", 0.8, 25.0, 1000.0, chairs_fid=50.0),
            {"name": "real", "collection": "procedural", "what": "halves", "date": "2026-12-24", "reference": True,
             "fid": 0.4, "chairs_fid": 18.0, "shape_cov": 0.6},
            _row("anerf-triplane@real", "real", 0.6, 30.0, 700.0, chairs_fid=15.0),
            _row("hologan@real", "real", 0.9, 60.0, 500.0, chairs_fid=30.0),
            {"name": "real@real", "collection": "real", "what": "halves", "date": "2026-12-24", "reference": True,
             "fid": 0.55, "chairs_fid": 17.0}]
    (tmp_path / "results.json").write_text(json.dumps({"gan": rows, "nerf": [], "date": "2026-12-24",
                                                       "budget_minutes": 10.0, "command": "x", "threads": 2}))
    assert tool.main(["--tables-only", "--out", str(tmp_path), "--work", str(tmp_path / "work")]) == 0
    md = (tmp_path / "results.md").read_text()

    with (tmp_path / "table1.csv").open() as fh:
        t1 = list(csv.DictReader(fh))
    assert [r["name"] for r in t1] == ["anerf-triplane", "platonicgan", "hologan", "real"]  # Table 1 order, data last
    assert t1[-1]["shape_cov"] == "0.6"
    with (tmp_path / "table1_real.csv").open() as fh:
        assert [r["name"] for r in csv.DictReader(fh)] == ["anerf-triplane@real", "hologan@real", "real@real"]
    with (tmp_path / "table2.csv").open() as fh:  # both collections' systems, no reference rows
        assert [r["name"] for r in csv.DictReader(fh)] == ["anerf-triplane", "platonicgan", "hologan",
                                                           "anerf-triplane@real", "hologan@real"]
    # procedural: best baseline by FID is platonicgan (0.8): 0.5 is 38 % lower; chairs: hologan 40 -> 20 is 50 % lower
    assert "FID 0.500, 38 % lower than the best baseline (platonicgan, 0.800)" in md
    assert "FID 20.0, 50 % lower than the best baseline there (hologan, 40.0)" in md
    assert "vs hologan: 2.00x faster per epoch (50.0 vs 100.0 s), peak memory 60 % higher (800 vs 500 MB)" in md
    assert "vs platonicgan: 2.00x slower per epoch" in md
    # real chairs: their own claims section
    assert "## The paper's claims on the real chairs" in md
    assert "FID 0.600, 33 % lower than the best baseline (hologan@real, 0.900)" in md
