"""Data: the scenario schema, the simulator, real-data readers and the learning tasks."""

from pathlib import Path

from arnp_pyro.data.scenario_set import ScenarioFolder, ScenarioSet
from arnp_pyro.data.schema import KINDS, SchemaError

from .neighbours import PAPER_ROLES, SLOTS
from .readers.commonroad import is_commonroad_file, read_commonroad
from .readers.highd import is_highd_folder, read_highd
from .readers.interaction import is_interaction_folder, read_interaction
from .readers.kinematics import read_kinematics_csv, read_kinematics_folder, real_i80_stats
from .readers.lcmat import read_lc_mat, write_lc_mat
from .readers.ngsim import read_ngsim
from .simulator import SimConfig, simulate, simulate_to
from .tasks import Batch, Normalizer, TaskConfig, TaskSet

__all__ = [
    "SLOTS",
    "PAPER_ROLES",
    "KINDS",
    "ScenarioSet",
    "ScenarioFolder",
    "SchemaError",
    "SimConfig",
    "simulate",
    "simulate_to",
    "read_ngsim",
    "read_commonroad",
    "read_highd",
    "read_interaction",
    "read_lc_mat",
    "write_lc_mat",
    "read_kinematics_csv",
    "read_kinematics_folder",
    "real_i80_stats",
    "TaskConfig",
    "TaskSet",
    "Batch",
    "Normalizer",
    "SPLITS",
    "load_any",
    "load_or_simulate",
    "split_where_missing",
    "detect_format",
]

#: the splits of a data set, by scenario
SPLITS = ("train", "val", "test")


def detect_format(path) -> str:
    """'scenarios' (folder of Parquet), 'highd' (a folder of highD recordings, or one
    ``NN_tracks.csv``), 'interaction' (INTERACTION's folder, a location's folder or one
    ``vehicle_tracks_NNN.csv``, with its Lanelet2 map), 'kinematics' (CSV folder or file),
    'mat', 'ngsim' or 'commonroad' (a CommonRoad XML file, or a folder of them)."""
    p = Path(path)
    if not p.exists():
        raise SchemaError(f"{p}: no such file or folder")
    if p.is_dir():
        if (p / "tracks.parquet").exists() or (p / "frames.parquet").exists():
            return "scenarios"
        if is_highd_folder(p):
            return "highd"
        if is_interaction_folder(p):
            return "interaction"
        if list(p.glob("*.csv")):
            return "kinematics"
        if any(is_commonroad_file(f) for f in p.rglob("*.xml")):
            return "commonroad"  # in the folder or its subfolders (MONA's East/, West/)
        raise SchemaError(
            f"{p}: a folder, but neither a scenario set (tracks.parquet, scenarios.parquet), "
            "a folder of ego-kinematics CSV files nor a folder of CommonRoad XML files"
        )
    if p.suffix.lower() == ".mat":
        return "mat"
    if p.name.endswith("_tracks.csv") and is_highd_folder(p):
        return "highd"
    if p.name.startswith("vehicle_tracks_") and is_interaction_folder(p):
        return "interaction"
    if is_commonroad_file(p):
        return "commonroad"
    with open(p, encoding="utf-8", errors="replace") as fh:
        first = fh.readline()
    if first.startswith("veh_id") and "target_vel_x" in first:
        return "kinematics"
    if "Vehicle_ID" in first or len(first.split()) == 18:
        return "ngsim"
    raise SchemaError(
        f"{p}: unknown format; expected a scenario-set folder, an LC_NGSIM .mat file, a raw NGSIM "
        "trajectory file (18 whitespace columns or the CSV with a Vehicle_ID header), an "
        "ego-kinematics CSV (veh_id,target_vel_x,...) or a CommonRoad XML file"
    )


def load_any(path, split_seed: int | None = 0, **kwargs) -> ScenarioSet:
    """Read any supported data set into a :class:`ScenarioSet` (format detected).

    A set without a train/val/test split (one written by ``arnp simulate``, the I-80 files)
    gets one by scenario, :meth:`ScenarioSet.with_split` with ``split_seed``, and its
    ``meta["split"]`` (and so its printed form) says so; ``split_seed=None`` leaves it
    without, for a caller that splits with its own seed."""
    fmt = detect_format(path)
    if fmt == "scenarios":
        sset = ScenarioSet.load(path)
    elif fmt == "mat":
        sset = read_lc_mat(path, **kwargs)
    elif fmt == "ngsim":
        sset = read_ngsim(path, **kwargs)[0]
    elif fmt == "commonroad":
        sset = read_commonroad(path, **kwargs)[0]
    elif fmt == "highd":
        sset = read_highd(path, **kwargs)[0]
    elif fmt == "interaction":
        sset = read_interaction(path, **kwargs)[0]
    else:
        p = Path(path)
        sset = read_kinematics_folder(p) if p.is_dir() else read_kinematics_csv(p)
    return sset if split_seed is None else split_where_missing(sset, split_seed)


def split_where_missing(sset: ScenarioSet, seed: int, needs=SPLITS) -> ScenarioSet:
    """``sset`` as it is where its split has each of ``needs``; otherwise split again by
    scenario (:meth:`ScenarioSet.with_split` with ``seed``), its ``meta["split"]`` (and so its
    printed form) saying so."""
    if set(sset.scenarios["split"]) >= set(needs):
        return sset
    out = sset.with_split(seed=seed)
    out.meta["split"] = f"assigned: by scenario, seed {seed}"
    return out


def load_or_simulate(
    data, n_scenarios: int, seed: int, regime: str = "i80", cache_dir=None, progress: bool = False
) -> ScenarioSet:
    """``data`` as a :class:`ScenarioSet`: one given, or a path read by :func:`load_any` (with
    no split added). Where ``data`` is None, ``n_scenarios`` simulated with ``seed`` in the
    simulator's ``regime`` (with a progress bar if ``progress``), kept in ``cache_dir`` when it
    is given so that a set is simulated once."""
    if isinstance(data, ScenarioSet):
        return data
    if data:
        return load_any(data, split_seed=None)
    name = f"sim-{regime}-v2-n{n_scenarios}-s{seed}"
    cache = None if cache_dir is None else Path(cache_dir) / name
    if cache is not None and cache.exists():
        return ScenarioSet.load(cache)
    sset = simulate(n_scenarios=n_scenarios, seed=seed, regime=regime, progress=progress)
    if cache is not None:
        sset.save(cache)
    return sset
