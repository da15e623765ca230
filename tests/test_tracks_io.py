"""--tracks CSV: round trip, tolerant parsing, and every error path naming file, line and field."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from companion.core.scenario import chapter5_scenario
from companion.core.tracks import Tracks
from companion.errors import TracksFileError
from companion.tracks_io import load_tracks_csv, save_tracks_csv


def write(tmp_path: Path, text: str, name: str = "tracks.csv") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


GOOD = """t_s,vehicle,x_m,y_m
0,a,0,0
0,b,100,0
2,a,10,0
2,b,100,20
4,a,20,0
4,b,100,40
"""


def test_round_trip_of_a_generated_scenario(tmp_path: Path) -> None:
    tracks = chapter5_scenario(3, duration_s=600.0)
    p = tmp_path / "s3.csv"
    save_tracks_csv(tracks, p)
    back = load_tracks_csv(p)
    assert back.names == tracks.names
    np.testing.assert_array_equal(back.t_s, tracks.t_s)
    np.testing.assert_array_equal(back.pos_m, tracks.pos_m)
    np.testing.assert_allclose(back.vel_mps, np.gradient(tracks.pos_m, tracks.t_s, axis=1))
    # differences of the 2 s samples are close to the true velocities (turns make them differ a little)
    dv = np.abs(back.vel_mps - tracks.vel_mps)
    assert np.max(dv) < 1.0 and np.median(dv) < 1e-6
    save_tracks_csv(back, tmp_path / "again.csv")
    assert (tmp_path / "again.csv").read_text() == p.read_text()


def test_velocities_by_differences_and_order_of_first_appearance(tmp_path: Path) -> None:
    tr = load_tracks_csv(write(tmp_path, GOOD))
    assert tr.names == ("a", "b") and tr.n == 2 and tr.step_s == 2.0
    np.testing.assert_allclose(tr.vel_mps[0], [[5.0, 0.0]] * 3)
    np.testing.assert_allclose(tr.vel_mps[1], [[0.0, 10.0]] * 3)


def test_rows_in_any_order_extra_columns_blank_lines_and_many_trackers(tmp_path: Path) -> None:
    text = """note,y_m,vehicle,t_s,x_m,alt_m
x,0,c,0,7,1
z,0,b,0,100,1

y,0,a,0,0,1
,20,b,2,100,1
,0,a,2,10,1
,3,c,2,7,1
"""
    tr = load_tracks_csv(write(tmp_path, text))
    assert tr.names == ("c", "b", "a")
    np.testing.assert_allclose(tr.pos_m[2], [[0, 0], [10, 0]])
    np.testing.assert_allclose(tr.pos_m[0, :, 1], [0, 3])


def err(path: Path) -> TracksFileError:
    with pytest.raises(TracksFileError) as info:
        load_tracks_csv(path)
    return info.value


@pytest.mark.parametrize(
    ("text", "line", "fld", "words"),
    [
        ("t_s,vehicle,x_m\n0,a,0\n", 1, "y_m", "missing column"),
        ("t_s,vehicle,x_m,y_m,t_s\n0,a,0,0,0\n", 1, "t_s", "more than once"),
        ("t_s,vehicle,x_m,y_m\n0,a,0,0\n0,b,zero,0\n", 3, "x_m", "not a number"),
        ("t_s,vehicle,x_m,y_m\n0,a,0,0\n0,b,0,nan\n", 3, "y_m", "finite"),
        ("t_s,vehicle,x_m,y_m\n0,a,0,0\ninf,b,0,0\n", 3, "t_s", "finite"),
        ("t_s,vehicle,x_m,y_m\n0,a,0,0\n0,b,0\n", 3, "y_m", "missing value"),
        ("t_s,vehicle,x_m,y_m\n0,a,0,0\n0,,0,0\n", 3, "vehicle", "missing value"),
        ("t_s,vehicle,x_m,y_m\n0,a,0,0\n2,a,0,0\n1,a,0,0\n", 4, "t_s", "backwards"),
        ("t_s,vehicle,x_m,y_m\n0,a,0,0\n2,a,0,0\n2,a,1,1\n", 4, "t_s", "duplicate"),
        ("t_s,vehicle,x_m,y_m\n0,a,0,0\n2,a,0,0\n0,b,0,0\n2,b,0,0\n0,b,1,1\n", 6, "t_s", "duplicate"),
        ("t_s,vehicle,x_m,y_m\n0,a,0,0\n2,a,0,0\n5,a,0,0\n0,b,0,0\n2,b,0,0\n5,b,0,0\n", 4, "t_s", "uniform"),
        ("t_s,vehicle,x_m,y_m\n0,a,0,0\n2,a,0,0\n1,b,0,0\n3,b,0,0\n", 4, "t_s", "different time grids"),
        ("t_s,vehicle,x_m,y_m\n0,a,0,0\n2,a,0,0\n0,b,0,0\n2,b,0,0\n4,b,0,0\n", 6, "t_s", "time grids"),
        ("t_s,vehicle,x_m,y_m\n0,a,0,0\n0,b,0,0\n", 2, "t_s", "at least 2"),
        ("t_s,vehicle,x_m,y_m\n0,a,0,0\n2,a,1,0\n", None, "vehicle", "at least 2 trackers"),
        ("t_s,vehicle,x_m,y_m\n", 1, None, "no data rows"),
        ("", None, None, "empty file"),
        ("\n\n", None, None, "empty file"),
    ],
)
def test_every_error_names_file_line_and_field(
    tmp_path: Path, text: str, line: int | None, fld: str | None, words: str
) -> None:
    p = write(tmp_path, text, "bad.csv")
    e = err(p)
    assert e.path == str(p) and e.line == line and e.field == fld
    msg = str(e)
    assert words in msg and str(p) in msg and "\n" not in msg
    if line is not None:
        assert f"{p}:{line}" in msg
    if fld is not None:
        assert f"'{fld}'" in msg


def test_unreadable_and_binary_files(tmp_path: Path) -> None:
    e = err(tmp_path / "nope.csv")
    assert "cannot read" in str(e) and "nope.csv" in str(e)
    p = tmp_path / "bin.csv"
    p.write_bytes(b"t_s,vehicle,x_m,y_m\n0,\xff\xfe,0,0\n")
    assert "UTF-8" in str(err(p))


def test_tracks_validation_is_reused(tmp_path: Path) -> None:
    tr = load_tracks_csv(write(tmp_path, GOOD))
    assert isinstance(tr, Tracks)
    assert not tr.pos_m.flags.writeable


def test_rows_grouped_by_vehicle(tmp_path: Path) -> None:
    text = "t_s,vehicle,x_m,y_m\n0,a,0,0\n2,a,10,0\n4,a,20,0\n0,b,100,0\n2,b,100,20\n4,b,100,40\n"
    a = load_tracks_csv(write(tmp_path, text, "grouped.csv"))
    b = load_tracks_csv(write(tmp_path, GOOD))
    np.testing.assert_array_equal(a.pos_m, b.pos_m)
    np.testing.assert_array_equal(a.t_s, b.t_s)
