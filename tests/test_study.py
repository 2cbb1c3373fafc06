"""``arnp study`` on a tiny setting: equal trials per model, seeds table, ablations, resumption,
and the tuned settings read back by ``arnp reproduce --tuned``."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("optuna")

from arnp_pyro.data import SchemaError  # noqa: E402
from arnp_pyro.experiments.common import fit_fields, read_tuned  # noqa: E402
from arnp_pyro.experiments.study import StudyConfig, study  # noqa: E402

TINY = dict(
    n_scenarios=30,
    models=("arnp", "blr", "cv"),
    trials=2,
    trial_steps=4,
    final_steps=4,
    seeds=(0, 1),
    ablations=("no latent path",),
    eval_t0_step_s=2.0,
    num_samples=4,
)


@pytest.fixture(scope="module")
def done(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    doc = study(StudyConfig(**TINY), out, progress=False)
    return out, doc


def test_every_learned_model_gets_the_same_trials(done):
    out, doc = done
    tuned = json.loads((out / "tuned.json").read_text())
    assert {m: v["trials"] for m, v in tuned["models"].items()} == {"arnp": 2, "blr": 2}
    assert "cv" not in tuned["models"]  # nothing to tune
    a = tuned["models"]["arnp"]
    assert set(a["params"]) >= {"lr", "width", "lr_schedule"} and a["best_val_nll"] is not None
    assert a["model"]["hidden"][0] == a["params"]["width"]


def test_seeds_table_and_ablations(done):
    out, doc = done
    assert set(doc["seeds"]) == {"arnp", "blr", "cv"}
    for t in doc["seeds"].values():
        assert t["seeds"] == 2
        r3 = t["all"]["lateral_rmse"]["3"]
        assert r3["mean"] > 0 and r3["sd"] >= 0
    # closed forms do not depend on the training seed
    assert doc["seeds"]["cv"]["all"]["lateral_rmse"]["3"]["sd"] == pytest.approx(0.0, abs=1e-9)
    assert [a["ablation"] for a in doc["ablations"]] == [
        "no latent path",
        "z at its mean when predicting",
    ]
    base, at_mean = doc["ablation_base"]["all"], doc["ablations"][1]["scores"]["all"]
    assert at_mean["n"] == base["n"] and at_mean["nll"] != base["nll"]  # same forecasts, other z
    report = (out / "study.md").read_text()
    assert "## Ablations of the tuned ARNP" in report and "no latent path" in report
    assert "± " in report


def test_intent_for_every_model(done):
    out, doc = done
    assert set(doc["intent"]) == {"arnp", "blr", "cv"}
    for v in doc["intent"].values():
        assert sum(v["n"].values()) > 0 and 0.0 <= v["mass_correct"] <= 1.0
    assert (out / "intent.png").stat().st_size > 5_000
    assert "## Intent" in (out / "study.md").read_text()


def test_a_rerun_resumes_without_new_trials(done):
    import optuna

    out, doc = done
    victim = out / "results" / "seeds" / "arnp-s1.json"
    before = json.loads(victim.read_text())["scores"]
    victim.unlink()  # as if the study had been killed before this job wrote its result
    again = study(StudyConfig(**TINY), out, progress=False)
    st = optuna.load_study(study_name="causal-arnp", storage=f"sqlite:///{out / 'study.db'}")
    assert len(st.trials) == 2  # no trial was run again
    assert json.loads(victim.read_text())["scores"] == before  # the completed run was reused
    assert again["seeds"] == doc["seeds"]


def test_fit_fields_are_independent_of_the_steps():
    f = fit_fields({"lr": 1e-3, "lr_schedule": "decay", "kl_anneal": 0.25}, 400)
    assert f["lr"] == 1e-3 and f["kl_anneal_steps"] == 100
    assert f["lr_decay"] ** 400 == pytest.approx(0.1)
    assert fit_fields({"lr_schedule": "constant"}, 400) == {}


def test_reproduce_reads_tuned_settings(done, tmp_path):
    out, _ = done
    t = read_tuned(out / "tuned.json")
    assert t["arnp"]["model"]["hidden"][0] in (64, 128, 256)
    with pytest.raises(SchemaError, match="no such file"):
        read_tuned(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(SchemaError, match="bad.json: not a tuned.json"):
        read_tuned(bad)


def _children(pid: int) -> set[int]:
    from pathlib import Path

    kids = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            kids.add(int(stat.parent.name))
    return kids


@pytest.mark.skipif(not __import__("os").path.exists("/proc/self/stat"), reason="needs /proc")
def test_workers_end_when_the_study_is_killed():
    """SIGKILL of the main process (no handler can run) must not leave workers training."""
    import os
    import signal
    import subprocess
    import sys
    import time

    code = (
        "import time; from arnp_pyro.experiments.common import run_parallel; "
        "run_parallel(time.sleep, [(120,), (120,)], 2, 'x', False)"
    )
    main = subprocess.Popen([sys.executable, "-c", code])
    try:
        deadline = time.time() + 60
        workers = set()
        while time.time() < deadline and len(workers) < 2:
            time.sleep(0.5)
            workers = {p for p in _children(main.pid)
                       if "spawn_main" in open(f"/proc/{p}/cmdline").read()}  # fmt: skip
        assert len(workers) == 2, "the workers did not start"
        os.kill(main.pid, signal.SIGKILL)
        main.wait()
        # a worker still importing when its parent dies starts its watch after the imports:
        # on a loaded machine that took over 20 s; without the watch it would sleep 120 s
        deadline = time.time() + 60
        while time.time() < deadline and any(os.path.exists(f"/proc/{p}") for p in workers):
            time.sleep(0.5)

        def running(p):  # a zombie (state Z) has ended
            return (
                os.path.exists(f"/proc/{p}")
                and open(f"/proc/{p}/stat").read().rsplit(")", 1)[1].split()[0] != "Z"
            )

        alive = [p for p in workers if running(p)]
        assert not alive, f"workers {alive} outlived the killed study"
    finally:
        if main.poll() is None:
            main.kill()


def test_only_the_first_trials_count():
    """Workers finishing together may complete more trials than asked: they are not used."""
    import optuna

    from arnp_pyro.experiments.study import _best

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    st = optuna.create_study()
    for v in (5.0, 4.0, 3.0, 1.0):
        st.enqueue_trial({"x": v})
    st.optimize(lambda t: t.suggest_float("x", 0, 10), n_trials=4)
    b = _best(st, 2)
    assert b["trials"] == 2 and b["best_val_nll"] == 4.0


def test_a_study_killed_during_a_trial_marks_it_and_completes(tmp_path):
    """SIGKILL while a trial runs: the rerun fails that trial through the heartbeat (it is
    marked, not counted), still completes the same number of trials, and writes the report."""
    import os
    import signal
    import sqlite3
    import subprocess
    import sys
    import time

    import optuna

    kw = {**TINY, "models": ("arnp",), "trial_steps": 40, "seeds": (0,), "heartbeat_s": 1}
    code = (
        "from arnp_pyro.experiments.study import StudyConfig, study; "
        f"study(StudyConfig(**{kw!r}), {str(tmp_path)!r}, progress=False)"
    )
    proc = subprocess.Popen([sys.executable, "-c", code])
    db = tmp_path / "study.db"

    def states():
        if not db.exists():
            return {}
        try:
            with sqlite3.connect(db) as c:
                return dict(c.execute("select state, count(*) from trials group by state"))
        except sqlite3.OperationalError:  # tables not created yet
            return {}

    try:
        deadline = time.time() + 240
        while time.time() < deadline and not (
            states().get("COMPLETE", 0) >= 1 and states().get("RUNNING", 0) >= 1
        ):
            time.sleep(0.1)
        assert states().get("RUNNING", 0) >= 1, f"no running trial to kill: {states()}"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
    time.sleep(4)  # past the grace period of 3 heartbeats
    doc = study(StudyConfig(**kw), tmp_path, progress=False)
    st = optuna.load_study(study_name="causal-arnp", storage=f"sqlite:///{db}")
    by = {
        s.name: n for s, n in __import__("collections").Counter(t.state for t in st.trials).items()
    }
    assert by.get("COMPLETE") >= kw["trials"] and by.get("FAIL", 0) >= 1, by
    assert "RUNNING" not in by
    assert doc["tuned"]["models"]["arnp"]["trials"] == kw["trials"]
    assert (tmp_path / "study.md").exists() and doc["seeds"]["arnp"]["seeds"] == 1


def test_a_trial_killed_before_its_first_heartbeat_is_failed(tmp_path):
    """Optuna's stale check skips a RUNNING trial without a heartbeat (a worker killed between
    creating the trial and its first beat); the study fails such a trial once it is older than
    the grace period, and leaves begun or young trials alone."""
    import time
    import warnings

    import optuna
    from optuna.trial import TrialState

    from arnp_pyro.experiments.study import _fail_unstarted

    storage = optuna.storages.RDBStorage(f"sqlite:///{tmp_path / 's.db'}", heartbeat_interval=1)
    st = optuna.create_study(study_name="s", storage=storage)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # ask() outside optimize() warns about the heartbeat
        dead, alive = st.ask(), st.ask()
        alive.set_user_attr("begun", True)
        time.sleep(1.2)
        young = st.ask()
    optuna.storages.fail_stale_trials(st)  # Optuna's own check: it misses the dead trial
    assert st.trials[dead.number].state == TrialState.RUNNING
    _fail_unstarted(st, grace_s=1.0)
    states = {t.number: t.state for t in st.get_trials(deepcopy=False)}
    assert states == {
        dead.number: TrialState.FAIL,
        alive.number: TrialState.RUNNING,
        young.number: TrialState.RUNNING,
    }


def test_longest_jobs_start_first_and_results_keep_the_jobs_order():
    """``run_longest_first`` submits the jobs by decreasing cost (one worker: the calls show the
    order) and gives each result back at its job's place; a mutant that returns the results in
    the order they ran would put 3's result first."""
    from arnp_pyro.experiments.common import run_longest_first

    calls = []

    def job(k):
        calls.append(k)
        return k * 10

    cost = {1: 0.5, 2: 0.1, 3: 9.0}
    out = run_longest_first(job, [(1,), (2,), (3,)], lambda j: cost[j[0]], 1, "x", False)
    assert calls == [3, 1, 2] and out == [10, 20, 30]
