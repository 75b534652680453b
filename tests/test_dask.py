"""The Dask executor (LocalCluster, 2 workers) gives the same results as the local one."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from depthfix.campaign.batch import BatchOptions, evaluate_batch
from depthfix.errors import DepthfixError

SAME = 1e-12  # the same computation on the same inputs: equal to rounding


@pytest.mark.slow
def test_dask_matches_local(small_campaign: tuple[Path, Path], tmp_path: Path, json_leaves) -> None:
    root, fixtures = small_campaign
    local = evaluate_batch(root, fixtures, tmp_path / "local", BatchOptions(workers=2, progress=False))
    dask = evaluate_batch(root, fixtures, tmp_path / "dask", BatchOptions(workers=2, executor="dask",
                                                                          progress=False))
    assert local.count("ok") == dask.count("ok") == 4 and dask.executor == "dask" and dask.workers == 2
    for o in local.outcomes:
        a = json.loads((tmp_path / "local" / o.rel / "result.json").read_text(encoding="utf-8"))
        b = json.loads((tmp_path / "dask" / o.rel / "result.json").read_text(encoding="utf-8"))
        for section in ("metrics", "registration", "crop", "inputs", "parameters", "campaign"):
            fa, fb = json_leaves(a[section]), json_leaves(b[section])
            assert fa.keys() == fb.keys()
            for key, va in fa.items():
                if isinstance(va, float):
                    np.testing.assert_allclose(fb[key], va, rtol=0, atol=SAME, err_msg=key)
                else:
                    assert fb[key] == va, key
        ply_a = (tmp_path / "local" / o.rel / "errors.ply").read_bytes()
        assert (tmp_path / "dask" / o.rel / "errors.ply").read_bytes() == ply_a
    again = evaluate_batch(root, fixtures, tmp_path / "dask", BatchOptions(workers=2, executor="dask",
                                                                           progress=False))
    assert again.count("skipped") == 4  # resuming works the same on Dask


def test_dask_options() -> None:
    with pytest.raises(DepthfixError, match="--scheduler needs --executor dask"):
        BatchOptions(scheduler="tcp://127.0.0.1:8786")
    with pytest.raises(DepthfixError, match="--executor 'ray' is unknown"):
        BatchOptions(executor="ray")


def test_unreachable_scheduler(small_campaign: tuple[Path, Path], tmp_path: Path,
                               monkeypatch: pytest.MonkeyPatch) -> None:
    import depthfix.campaign.cluster as cluster

    monkeypatch.setattr(cluster, "DASK_CONNECT_TIMEOUT_S", 1.0)
    root, fixtures = small_campaign
    with pytest.raises(DepthfixError, match="cannot reach the Dask scheduler"):
        evaluate_batch(root, fixtures, tmp_path / "r", BatchOptions(executor="dask", scheduler="tcp://127.0.0.1:9",
                                                                    progress=False))


@pytest.mark.parametrize(("address", "why"), [
    ("not a url", "Invalid url scheme"),
    ("tcp://host:notaport", "invalid literal"),
    ("http://10.0.0.5:8786", "unknown scheme 'http'"),
    ("tcp://127.0.0.1:99999", "port 99999 is not 1 to 65535"),
])
def test_malformed_scheduler_is_one_error_line_before_anything_runs(small_campaign: tuple[Path, Path],
                                                                     tmp_path: Path, address: str, why: str) -> None:
    root, fixtures = small_campaign
    p = subprocess.run([sys.executable, "-m", "depthfix.cli", "evaluate-batch", str(root), "--fixtures",
                        str(fixtures), "--out", str(tmp_path / "r"), "--executor", "dask", "--scheduler", address],
                       capture_output=True, encoding="utf-8", check=False)
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    lines = p.stderr.strip().splitlines()
    assert lines[0].startswith(f"error: --scheduler {address!r} is not a Dask scheduler address") and why in lines[0]
    assert lines[1].startswith("  hint:") and len(lines) == 2
    assert not (tmp_path / "r").exists()  # refused before the results folder was made
