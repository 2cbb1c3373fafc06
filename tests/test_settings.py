"""Settings declare each range once, in the field's metadata: the settings' own check and the
command line's option both read it, so they refuse the same values."""

import dataclasses

import pytest

from arnp_pyro.cli import build_parser
from arnp_pyro.cli.options import FIELD_TYPES
from arnp_pyro.experiments.common import JobSettings, SamplingSettings
from arnp_pyro.experiments.cross_site import CrossSiteConfig
from arnp_pyro.experiments.learning_curve import LearningCurveConfig
from arnp_pyro.experiments.reproduce import ReproduceConfig
from arnp_pyro.experiments.study import StudyConfig
from arnp_pyro.experiments.train import TrainSettings
from arnp_pyro.inference.svi import FitConfig

#: each settings class with the command that takes it and what that command needs besides
COMMANDS = {
    ReproduceConfig: ["reproduce", "--out", "x"],
    StudyConfig: ["study", "--out", "x"],
    CrossSiteConfig: ["cross-site", "--out", "x"],
    LearningCurveConfig: ["learning-curve", "--out", "x"],
    TrainSettings: ["train", "--out", "x", "--model", "cv"],
    SamplingSettings: ["predict", "--run", "r", "--out", "x"],
}
NEEDED = {CrossSiteConfig: {"sites": ("sim:i80", "sim:us101")}}


def _numbers(cls):
    return [f for f in dataclasses.fields(cls) if str(f.type).split(" ")[0] in ("int", "float")]


@pytest.mark.parametrize("cls", [*COMMANDS, JobSettings, FitConfig], ids=lambda c: c.__name__)
def test_every_number_declares_its_range_and_no_table_repeats_it(cls):
    for f in _numbers(cls):
        if f.name == "seed":
            continue  # any integer
        assert "range" in f.metadata, f"{cls.__name__}.{f.name} declares no range"
        lo, hi = f.metadata["range"]
        assert hi is None or lo < hi
        # a name the by-name table also types would be a second declaration (TaskConfig's two
        # seconds stay there: the data layer's dataclass)
        assert f.name not in FIELD_TYPES or f.name in ("history_s", "horizon_s"), f.name


@pytest.mark.parametrize("cls", list(COMMANDS), ids=lambda c: c.__name__)
def test_the_command_line_and_the_settings_refuse_the_same_values(cls, capsys):
    argv = COMMANDS[cls]
    for f in _numbers(cls):
        if "range" not in f.metadata:
            continue
        lo, hi = f.metadata["range"]
        flag = "--" + f.name.replace("_", "-")
        below = lo - 1 if str(f.type).startswith("int") else lo  # floats exclude lo
        with pytest.raises(SystemExit):
            build_parser().parse_args([*argv, flag, str(below)])
        assert "out of range" in capsys.readouterr().err, flag
        with pytest.raises(ValueError, match=f"{cls.__name__}.{f.name} must"):
            cls(**{**NEEDED.get(cls, {}), f.name: below})
        at = lo if str(f.type).startswith("int") else (hi if hi < float("inf") else lo + 1.0)
        ns = build_parser().parse_args([*argv, flag, str(at)])
        assert getattr(ns, f.name) == at
        pair = {"min_steps": 1} if f.name == "max_steps" else {}  # min_steps <= max_steps
        cls(**{**NEEDED.get(cls, {}), **pair, f.name: at})  # the bound itself is taken by both
