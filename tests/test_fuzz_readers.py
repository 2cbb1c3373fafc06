"""Property-based tests: every reader, given a corrupted file, gives a clear error naming the file
or a clean read whose tensors are finite (never a traceback from inside a library, never a NaN).

The corruptions and the judging rule are in ``tests/corrupt.py``; its campaign
(``python tests/corrupt.py --trials 400``) gives the README's tally.
"""

import tempfile
from pathlib import Path

import pytest
from corrupt import FORMATS, OPS, judge, make_case
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st


@pytest.mark.parametrize("fmt", FORMATS)
def test_uncorrupted_files_read(fmt, tmp_path):
    """The starting files are valid: a corruption is what makes a case fail."""
    outcome, detail = judge(make_case(fmt, [], 0, tmp_path))
    assert outcome == "read", detail


@pytest.mark.slow
@settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(
    fmt=st.sampled_from(FORMATS),
    ops=st.lists(st.sampled_from(OPS), min_size=1, max_size=3),
    seed=st.integers(0, 2**31 - 1),
)
def test_corrupted_file_gives_a_clear_error_or_a_clean_read(fmt, ops, seed):
    with tempfile.TemporaryDirectory() as d:
        outcome, detail = judge(make_case(fmt, ops, seed, Path(d)))
    assert outcome in ("error", "read"), f"{fmt} {ops}: {detail}"


@pytest.mark.parametrize(
    "fmt,ops,needle",
    [
        ("ngsim_txt", ["binary_garbage"], "cannot parse"),
        ("ngsim_csv", ["empty_table"], "no rows"),
        ("ngsim_txt", ["huge_cell:Vehicle_ID"], "column 'Vehicle_ID'"),
        ("ngsim_csv", ["inf_cell:Local_X"], "column 'Local_X'"),
        ("ngsim_txt", ["text_cell:Lane_ID"], "column 'Lane_ID'"),
        ("kinematics", ["inf_cell:target_vel_x"], "not a finite number"),
        ("parquet", ["nan_cell:x"], "column 'x'"),
        ("parquet", ["drop_column:lane_id"], "missing column"),
        ("mat", ["empty_table"], "empty"),
    ],
)
def test_known_corruptions_are_named(fmt, ops, needle, tmp_path):
    """Cases the campaign found (binary bytes, a header without rows, a huge id) and classics."""
    outcome, detail = judge(make_case(fmt, ops, 3, tmp_path))
    assert outcome == "error" and needle in detail, detail


def test_mat_non_finite_speed_or_size_named(tmp_path):
    """Found by the campaign: an inf in a neighbour's acceleration reached the tensors."""
    outcome, detail = judge(make_case("mat", ["inf_cell:ay"], 5, tmp_path))
    assert outcome == "error" and ".a(" in detail and "not finite" in detail, detail
