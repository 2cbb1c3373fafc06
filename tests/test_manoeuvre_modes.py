"""The manoeuvre-mode study (``studies/manoeuvre_modes.py``): on a transfer's site and runs, the
mode decoder trained with the real-only runs' settings and scored beside them, pooled over
seeds; bad folders refused in one line before any work."""

import json

import pytest
import torch
from study_scripts import load

from arnp_pyro.data import simulate
from arnp_pyro.experiments import transfer as tj
from arnp_pyro.experiments.transfer import TransferConfig

mm = load("manoeuvre_modes")


@pytest.fixture(scope="module")
def transfer_out(tmp_path_factory):
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("mm")
    site = root / "real"
    simulate(n_scenarios=24, seed=3, regime="us101", keep_fraction=0.5).with_split(seed=0).save(
        site
    )
    cfg = TransferConfig(data=str(site), models=("arnp",), floors=("cv", "blr"), seeds=(0, 1),
                         pretrain_sizes=(), steps=6, num_samples=4, batch_size=4, fit_trials=1,
                         fit_scenarios=10)  # fmt: skip
    tj.transfer(cfg, root / "t", progress=False)
    return root / "t"


def test_the_modes_are_trained_as_the_real_only_runs_and_scored_beside_them(transfer_out, tmp_path):
    out = tmp_path / "mm"
    assert mm.main(["--transfer-out", str(transfer_out), "--out", str(out), "--seeds", "0,1",
                    "--num-samples", "4"]) == 0  # fmt: skip
    for s in (0, 1):
        run = json.loads((out / "runs" / f"s{s}" / "arnp-modes" / "config.json").read_text())
        ref = json.loads((transfer_out / "runs" / f"s{s}" / "arnp" / "real" / "config.json")
                         .read_text())  # fmt: skip
        assert run["model_config"]["manoeuvre_modes"] is True
        assert run["model_config"]["n_modes"] == 3
        assert not ref["model_config"].get("manoeuvre_modes")
        # the ablation's settings: the same steps, batch, learning rate and seed
        for k in ("steps", "batch_size", "lr"):
            assert run["fit_config"][k] == ref["fit_config"][k]
        assert run["seed"] == ref["seed"] == s
    res = json.loads((out / "manoeuvre_modes.json").read_text())
    assert set(res["models"]) == {"arnp", "arnp-modes", "cv", "blr"}
    assert res["seeds"] == [0, 1] and res["steps"] == 6
    for m in res["models"].values():
        assert set(m["scores"]) == {"none", "conformal", "mondrian"}
        # the seeds pooled: each test forecast once a seed
        assert m["scores"]["none"]["all"]["n_forecasts"] % 2 == 0
    assert set(res["paired_crossing_3s"]) == {"arnp-modes - arnp", "arnp-modes - cv",
                                              "arnp - cv", "arnp-modes - blr"}  # fmt: skip


def test_a_folder_without_the_transfers_data_or_runs_is_refused(transfer_out, tmp_path):
    with pytest.raises(SystemExit, match="no data/real"):
        mm.main(["--transfer-out", str(tmp_path), "--out", str(tmp_path / "o")])
    with pytest.raises(SystemExit, match=r"no real-only arnp-blr run of seeds \[0, 1\]"):
        mm.main(["--transfer-out", str(transfer_out), "--out", str(tmp_path / "o"),
                 "--seeds", "0,1", "--model", "arnp-blr"])  # fmt: skip
    assert not (tmp_path / "o").exists()  # nothing written
