"""``arnp cross-site`` on a tiny setting: every ordered pair of sites, one task for all, the
protocol falling back to the ego alone when a site has no neighbours."""

from __future__ import annotations

import json

import pytest

from arnp_pyro.cli import main
from arnp_pyro.data import SchemaError, simulate
from arnp_pyro.experiments.cross_site import CrossSiteConfig, cross_site, parse_site

TINY = dict(models=("blr", "cv"), steps=4, n_scenarios=24, num_samples=4, eval_t0_step_s=2.0)


@pytest.fixture(scope="module")
def sim_pair(tmp_path_factory):
    out = tmp_path_factory.mktemp("cross")
    cfg = CrossSiteConfig(sites=("sim:i80", "sim:us101"), frames=("road", "moving"), **TINY)
    doc = cross_site(cfg, out, progress=False)
    return out, doc


def test_every_pair_and_the_in_site_reference(sim_pair):
    out, doc = sim_pair
    assert doc["protocol"] == "causal"  # both simulated sites have neighbours
    pairs = {"sim-i80->sim-i80", "sim-i80->sim-us101", "sim-us101->sim-i80", "sim-us101->sim-us101"}
    assert set(doc["results"]["road"]["blr"]) == pairs
    # US-101's regime is the faster one: the report shows it in the ego speeds
    sp = doc["sites"]
    assert sp["sim-us101"]["ego_speed"]["p50"] != sp["sim-i80"]["ego_speed"]["p50"]
    # constant velocity's mean does not depend on where its spread was fitted: its lateral RMSE
    # on a test site is the same whichever site it was "trained" on, its NLL is not
    cv = doc["results"]["road"]["cv"]
    for b in ("sim-i80", "sim-us101"):
        r = [cv[f"{a}->{b}"]["all"]["lateral_rmse"]["3"] for a in ("sim-i80", "sim-us101")]
        assert r[0] == pytest.approx(r[1], rel=1e-6)
    nll = [cv[f"{a}->sim-us101"]["all"]["nll"] for a in ("sim-i80", "sim-us101")]
    assert nll[0] != pytest.approx(nll[1])
    blr = doc["results"]["road"]["blr"]
    assert blr["sim-i80->sim-us101"]["all"]["lateral_rmse"]["3"] != pytest.approx(
        blr["sim-us101->sim-us101"]["all"]["lateral_rmse"]["3"]
    )
    # in the moving frame constant velocity is the same forecast; BLR's inputs are not the same
    cvm = doc["results"]["moving"]["cv"]["sim-i80->sim-us101"]["all"]["lateral_rmse"]["3"]
    assert cvm == pytest.approx(cv["sim-i80->sim-us101"]["all"]["lateral_rmse"]["3"], rel=1e-5)
    blm = doc["results"]["moving"]["blr"]["sim-i80->sim-us101"]["all"]["lateral_rmse"]["3"]
    assert blm != pytest.approx(blr["sim-i80->sim-us101"]["all"]["lateral_rmse"]["3"])
    report = (out / "cross_site.md").read_text()
    assert "sim-i80->sim-us101" in report and "ego speed" in report
    assert "## Frame `moving`" in report
    assert json.loads((out / "cross_site.json").read_text())["results"] == doc["results"]


def test_a_site_without_neighbours_makes_every_site_ego_only(sim_pair, tmp_path):
    ego = simulate(n_scenarios=20, seed=3).ego_only().with_split(seed=0)
    ego.save(tmp_path / "egoset")
    cfg = CrossSiteConfig(sites=("sim:i80", f"mine={tmp_path / 'egoset'}"), **TINY)
    doc = cross_site(cfg, sim_pair[0], progress=False)  # the simulated site is reused
    assert doc["protocol"] == "causal-ego" and set(doc["sites"]) == {"sim-i80", "mine"}
    assert not doc["sites"]["mine"]["has_neighbours"]


def test_sites_are_named_and_checked(tmp_path, capsys):
    assert parse_site("sim:us101") == ("sim-us101", "sim:us101")
    assert parse_site("a=/x/y.csv") == ("a", "/x/y.csv")
    assert parse_site("/data/us101_cr/") == ("us101_cr", "/data/us101_cr/")
    with pytest.raises(ValueError, match="at least two"):
        CrossSiteConfig(sites=("sim:i80",))
    with pytest.raises(ValueError, match="names must differ"):
        CrossSiteConfig(sites=("sim:i80", "sim-i80=sim:us101"))
    with pytest.raises(ValueError, match="frames"):
        CrossSiteConfig(frames=("lab",))
    with pytest.raises(SchemaError, match="no such file"):
        cross_site(CrossSiteConfig(sites=("sim:i80", str(tmp_path / "nope")), **TINY), tmp_path)
    with pytest.raises(SystemExit) as e:  # argparse refuses it before any work
        main(["cross-site", "--out", str(tmp_path), "--models", "arnp,nosuch"])
    assert e.value.code == 2 and "unknown model(s) ['nosuch']" in capsys.readouterr().err
    assert not (tmp_path / "data").exists()


def test_two_workers_give_the_results_of_one(tmp_path):
    """Each training seeds itself: the same scores from one process and from two workers, at
    the same torch threads per job (an ARNP included, so that a training is compared)."""
    kw = dict(TINY, models=("arnp", "blr"), threads=1)
    one = cross_site(CrossSiteConfig(**kw), tmp_path / "one", progress=False)
    two = cross_site(CrossSiteConfig(workers=2, **kw), tmp_path / "two", progress=False)
    assert set(one["results"]["road"]["arnp"]) == set(two["results"]["road"]["arnp"])
    assert len(one["results"]["road"]["arnp"]) == 4
    assert one["results"] == two["results"]
    assert (one["workers"], two["workers"]) == (1, 2)
