"""Every notebook executes on a small setting and its own assertions hold."""

import os
from pathlib import Path

import jupytext
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.py"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_executes(path, tmp_path, monkeypatch):
    monkeypatch.setenv("ARNP_NOTEBOOK_SMALL", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    shared = Path(__file__).resolve().parents[1].parent / "shared" / "data"
    if (shared / "ngsim_i80_lane_change_kinematics").exists():  # the real I-80 panels of 01
        monkeypatch.setenv("ARNP_DATA", str(shared))
    nb = jupytext.read(path)
    client = NotebookClient(
        nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    )
    client.execute(env=dict(os.environ))
    assert (tmp_path / "fan_chart.png").exists() or path.stem != "quickstart"


def test_there_are_notebooks():
    assert NOTEBOOKS
