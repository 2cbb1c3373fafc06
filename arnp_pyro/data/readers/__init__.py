"""Readers of real data into the agent-track schema, one module per format: raw NGSIM
trajectory files (:mod:`.ngsim`), LC_NGSIM ``.mat`` files (:mod:`.lcmat`), ego-kinematics CSVs
(:mod:`.kinematics`) and CommonRoad XML scenarios at any frame rate (:mod:`.commonroad`, with
the road geometry in :mod:`.commonroad_roads`)."""

from .commonroad import is_commonroad_file, read_commonroad
from .kinematics import read_kinematics_csv, read_kinematics_folder, real_i80_stats
from .lcmat import read_lc_mat, write_lc_mat
from .ngsim import extract_ngsim, read_ngsim

__all__ = [
    "is_commonroad_file",
    "read_commonroad",
    "read_kinematics_csv",
    "read_kinematics_folder",
    "real_i80_stats",
    "read_lc_mat",
    "write_lc_mat",
    "read_ngsim",
    "extract_ngsim",
]
