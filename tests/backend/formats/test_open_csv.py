"""The open CSV session reader/writer: round trip, every error rule, missing-data filling.

Sessions are generated here with plain numpy (still sensors in fixed, tilted orientations), not with the
simulator, so these tests depend only on the format code.
"""

from __future__ import annotations

import io

import numpy as np
import pytest

from backend.formats import open_csv
from backend.formats.errors import FormatError
from backend.formats.open_csv import (
    COLUMNS,
    TRUTH_COLUMNS,
    read_session_csv,
    read_truth_csv,
    write_session_csv,
    write_truth_csv,
)
from estimator.recording import Recording
from estimator.warning_codes import AnalysisWarning as W

G = 9.81


def _rot(axis_angle):
    v = np.asarray(axis_angle, float)
    a = np.linalg.norm(v)
    k = v / a
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


def make_columns(duration=8.0, rate=100.0, seed=0, gyr_amp=0.0):
    """{column: (N,) array} of a valid session: still sensors, acc = Rᵀ·(0,0,g) + noise, gyro noise."""
    rng = np.random.default_rng(seed)
    n = int(round(duration * rate))
    t = np.arange(n) / rate
    cols = {"time_s": t}
    for seg, rv in (("thigh", [0.3, -1.2, 0.4]), ("shank", [1.4, 0.2, -0.5])):
        acc = (_rot(rv).T @ np.array([0.0, 0.0, G])) + rng.normal(0, 0.03, (n, 3))
        gyr = rng.normal(0, 0.005, (n, 3)) + gyr_amp * np.sin(2 * np.pi * 0.5 * t)[:, None]
        for i, ax in enumerate("xyz"):
            cols[f"{seg}_acc_{ax}"] = acc[:, i]
            cols[f"{seg}_gyr_{ax}"] = gyr[:, i]
    return cols


def to_lines(cols, columns=COLUMNS, fmt=repr):
    """Header + one text line per row (list index i = physical line i + 1)."""
    n = len(cols["time_s"])
    lines = [",".join(columns)]
    data = [np.asarray(cols[c]).tolist() for c in columns]
    for i in range(n):
        lines.append(",".join(fmt(d[i]) for d in data))
    return lines


def to_bytes(lines, newline="\n"):
    return (newline.join(lines) + newline).encode("utf-8")


def set_cell(lines, line_no, column, text):
    """Replace one cell; ``line_no`` is the 1-based physical line."""
    header = lines[0].split(",")
    fields = lines[line_no - 1].split(",")
    fields[header.index(column)] = text
    lines[line_no - 1] = ",".join(fields)


def read(lines, **kw):
    return read_session_csv(to_bytes(lines, **kw), name="s.csv")


def error_of(data, name="s.csv"):
    if isinstance(data, list):
        data = to_bytes(data)
    with pytest.raises(FormatError) as ei:
        read_session_csv(data, name=name)
    msg = str(ei.value)
    assert "\n" not in msg
    assert msg.startswith(name)
    return ei.value


@pytest.fixture(params=["fast", "careful"])
def path_mode(request, monkeypatch):
    """Run a test through the numpy.loadtxt fast path and through the per-line parser alone."""
    if request.param == "careful":
        monkeypatch.setattr(open_csv, "_loadtxt_chunk", lambda *a, **k: None)
    return request.param


def assert_same(rec, cols):
    assert np.array_equal(rec.time_s, cols["time_s"])
    for seg in ("thigh", "shank"):
        for sensor in ("acc", "gyr"):
            want = np.column_stack([cols[f"{seg}_{sensor}_{a}"] for a in "xyz"])
            assert np.array_equal(getattr(rec, f"{seg}_{sensor}"), want), f"{seg}_{sensor}"


# ------------------------------------------------------------------------------------------- valid files

def test_round_trip_is_exact(tmp_path, path_mode):
    cols = make_columns()
    rec = Recording(time_s=cols["time_s"],
                    thigh_acc=np.column_stack([cols[f"thigh_acc_{a}"] for a in "xyz"]),
                    thigh_gyr=np.column_stack([cols[f"thigh_gyr_{a}"] for a in "xyz"]),
                    shank_acc=np.column_stack([cols[f"shank_acc_{a}"] for a in "xyz"]),
                    shank_gyr=np.column_stack([cols[f"shank_gyr_{a}"] for a in "xyz"]))
    p = tmp_path / "session.csv"
    write_session_csv(p, rec)
    assert p.read_text().splitlines()[0] == ",".join(COLUMNS)
    back = read_session_csv(p)
    assert_same(back, cols)
    assert back.warnings == ()
    assert back.source == str(p)
    assert back.n_samples == 800 and abs(back.rate_hz - 100) < 1e-6
    # no temporary file left behind
    assert sorted(x.name for x in tmp_path.iterdir()) == ["session.csv"]


def test_bytes_source_uses_name_and_matches_path(tmp_path):
    lines = to_lines(make_columns())
    p = tmp_path / "a.csv"
    p.write_bytes(to_bytes(lines))
    a = read_session_csv(p)
    b = read_session_csv(to_bytes(lines), name="upload.csv")
    assert b.source == "upload.csv"
    assert np.array_equal(a.thigh_gyr, b.thigh_gyr)
    set_cell(lines, 9, "shank_acc_y", "oops")
    with pytest.raises(FormatError, match=r"^upload\.csv, line 9, column 'shank_acc_y'"):
        read_session_csv(to_bytes(lines), name="upload.csv")


def test_bom_crlf_and_trailing_blank_lines(path_mode):
    cols = make_columns()
    lines = to_lines(cols)
    data = b"\xef\xbb\xbf" + to_bytes(lines + ["", "  ", ""], newline="\r\n")
    rec = read_session_csv(data, name="s.csv")
    assert_same(rec, cols)
    # an error after a BOM + CRLF still names the right physical line
    set_cell(lines, 40, "thigh_gyr_z", "x")
    err = error_of(b"\xef\xbb\xbf" + to_bytes(lines, newline="\r\n"))
    assert err.line == 40 and err.column == "thigh_gyr_z"


def test_extra_columns_ignored_and_order_free(path_mode):
    cols = make_columns()
    cols["label"] = np.zeros(800)
    order = ["label", "shank_gyr_z", *reversed(COLUMNS[:-1]), "battery"]
    cols["battery"] = np.ones(800)
    lines = to_lines(cols, columns=order)
    # text and quoted text in an ignored column do not matter
    for i in range(1, len(lines)):
        lines[i] = '"walk, slow"' + lines[i][lines[i].index(","):]
    rec = read(lines)
    assert_same(rec, cols)


def test_header_names_are_trimmed_and_case_insensitive():
    cols = make_columns()
    lines = to_lines(cols)
    lines[0] = ",".join(f' "{c.upper()}" ' for c in COLUMNS)
    assert_same(read(lines), cols)


def test_numbers_with_spaces_and_exponents(path_mode):
    cols = make_columns()
    lines = to_lines(cols, fmt=lambda x: f" {x:.6e} ")
    rec = read(lines)
    assert np.allclose(rec.thigh_acc[:, 0], cols["thigh_acc_x"], rtol=1e-6)


def test_chunks_agree_and_count_lines(monkeypatch):
    """Files are parsed in chunks; line numbers stay physical across chunk boundaries."""
    monkeypatch.setattr(open_csv, "_CHUNK_ROWS", 37)
    cols = make_columns()
    lines = to_lines(cols)
    set_cell(lines, 300, "shank_acc_z", "")           # a missing value in one chunk only
    rec = read(lines)
    assert rec.n_samples == 800 and [w.code for w in rec.warnings] == ["input_samples_filled"]
    set_cell(lines, 777, "shank_acc_z", "1.2.3")
    err = error_of(lines)
    assert (err.line, err.column) == (777, "shank_acc_z") and "'1.2.3'" in str(err)


# ------------------------------------------------------------------------------------- structural errors

def test_empty_file():
    assert "empty" in str(error_of(b""))
    assert "empty" in str(error_of(b"\n  \r\n\n"))


def test_header_only():
    err = error_of(to_bytes([",".join(COLUMNS), ""]))
    assert "only a header" in str(err) and err.line == 1


def test_no_recognisable_header():
    err = error_of(b"a,b,c\n1,2,3\n")
    assert err.line == 1 and "no recognisable" in str(err) and "'a'" in str(err)


def test_numbers_instead_of_header():
    lines = to_lines(make_columns())
    err = error_of(lines[1:])
    assert err.line == 1 and "no header" in str(err)


@pytest.mark.parametrize("delim,label", [(";", "semicolon"), ("\t", "tab")])
def test_other_delimiters(delim, label):
    lines = [ln.replace(",", delim) for ln in to_lines(make_columns())]
    err = error_of(lines)
    assert err.line == 1
    assert "expected comma-separated" in str(err) and label in str(err)


def test_utf16_and_binary_files():
    lines = to_lines(make_columns(duration=6))
    assert "UTF-16" in str(error_of("\n".join(lines).encode("utf-16")))
    assert "zip" in str(error_of(b"PK\x03\x04" + b"\x00" * 100))
    assert "binary" in str(error_of(b"time_s\x00\x01\x02"))


def test_missing_columns_are_all_named():
    cols = make_columns()
    keep = [c for c in COLUMNS if c not in ("thigh_gyr_y", "shank_acc_z")]
    err = error_of(to_lines(cols, columns=keep))
    assert err.line == 1
    assert "thigh_gyr_y" in str(err) and "shank_acc_z" in str(err)
    assert "thigh_gyr_x" not in str(err)


def test_missing_column_hint_for_decorated_name():
    cols = make_columns()
    lines = to_lines(cols)
    lines[0] = lines[0].replace("time_s", "time_s [s]")
    err = error_of(lines)
    assert "time_s" in str(err) and "'time_s [s]'" in str(err)


def test_duplicate_required_column():
    cols = make_columns()
    lines = to_lines(cols, columns=COLUMNS + ("thigh_acc_y",))
    err = error_of(lines)
    assert err.line == 1 and err.column == "thigh_acc_y" and "more than once" in str(err)


@pytest.mark.parametrize("line_no", [2, 150, 801])
def test_non_numeric_cell(line_no, path_mode):
    lines = to_lines(make_columns())
    set_cell(lines, line_no, "thigh_acc_z", "9,81".replace(",", "#"))
    err = error_of(lines)
    assert (err.line, err.column) == (line_no, "thigh_acc_z")
    assert "not a number" in str(err) and "'9#81'" in str(err)


def test_long_bad_text_is_shortened():
    lines = to_lines(make_columns())
    set_cell(lines, 20, "shank_gyr_x", "x" * 500)
    msg = str(error_of(lines))
    assert len(msg) < 150 and "…" in msg


@pytest.mark.parametrize("delta", [-1, +1])
def test_row_with_wrong_field_count(delta, path_mode):
    lines = to_lines(make_columns())
    lines[56] = lines[56] + ",1.0" if delta > 0 else lines[56].rsplit(",", 1)[0]
    err = error_of(lines)
    assert err.line == 57 and f"{13 + delta} fields" in str(err) and "13" in str(err)


def test_blank_line_inside_data(path_mode):
    lines = to_lines(make_columns())
    lines.insert(100, "")
    err = error_of(lines)
    assert err.line == 101 and "blank line" in str(err)


def test_infinite_value():
    lines = to_lines(make_columns())
    set_cell(lines, 33, "shank_gyr_y", "inf")
    err = error_of(lines)
    assert (err.line, err.column) == (33, "shank_gyr_y") and "infinite" in str(err)


def test_nonexistent_file_and_directory(tmp_path):
    with pytest.raises(FormatError, match="no such file"):
        read_session_csv(tmp_path / "nope.csv")
    with pytest.raises(FormatError, match="directory"):
        read_session_csv(tmp_path)


# ------------------------------------------------------------------------------------------------ time

@pytest.mark.parametrize("text", ["", "NaN", "nan", "NA"])
def test_time_missing(text, path_mode):
    lines = to_lines(make_columns())
    set_cell(lines, 77, "time_s", text)
    err = error_of(lines)
    assert (err.line, err.column) == (77, "time_s") and "no value" in str(err)


def test_time_goes_backwards(path_mode):
    lines = to_lines(make_columns())
    lines[200], lines[201] = lines[201], lines[200]       # physical lines 201 and 202
    err = error_of(lines)
    assert (err.line, err.column) == (202, "time_s")
    assert "backwards" in str(err) and "t=2.0 s" in str(err) and "t=1.99 s" in str(err)


def test_time_repeats():
    lines = to_lines(make_columns())
    set_cell(lines, 11, "time_s", "0.08")
    err = error_of(lines)
    assert err.line == 11 and "repeats" in str(err)


def test_jitter_is_accepted_as_is(path_mode):
    cols = make_columns()
    rng = np.random.default_rng(5)
    # each timestamp ±2 ms: steps between 6 and 14 ms, within ±50 % of the 10 ms median
    cols["time_s"] = cols["time_s"] + rng.uniform(-0.002, 0.002, cols["time_s"].size)
    cols["time_s"][500:] += 0.0045                      # and one step of ≈ 14.5 ms
    assert np.max(np.diff(cols["time_s"])) < 1.5 * np.median(np.diff(cols["time_s"]))
    rec = read(to_lines(cols))
    assert_same(rec, cols)
    assert rec.warnings == ()


def test_short_time_gap_is_filled(path_mode):
    cols = make_columns()
    lines = to_lines(cols)
    del lines[301:306]                 # rows t=3.00..3.04 s (physical lines 302..306) dropped
    rec = read(lines)
    assert rec.n_samples == 800
    assert np.allclose(rec.time_s, cols["time_s"], atol=1e-12)
    # inserted samples lie on the straight line between the neighbours
    i0, i1 = 299, 305
    x = cols["thigh_acc_x"]
    want = x[i0] + (x[i1] - x[i0]) * np.arange(1, 6) / 6
    assert np.allclose(rec.thigh_acc[300:305, 0], want)
    assert np.array_equal(rec.thigh_acc[:300, 0], x[:300])
    assert len(rec.warnings) == 1
    w = rec.warnings[0]
    assert w.code == "input_samples_filled"
    assert "inserted 5 interpolated samples" in w.text and "line 301" in w.text and "t=2.990" in w.text


def test_one_dropped_row_is_a_gap():
    cols = make_columns()
    lines = to_lines(cols)
    del lines[600]                     # one row (t=5.99 s): a single step of 2 × the median
    rec = read(lines)
    assert rec.n_samples == 800 and np.allclose(rec.time_s, cols["time_s"], atol=1e-12)
    assert rec.warnings == (W("input_samples_filled",
                              "time gap after line 600: inserted 1 interpolated sample around t=5.980 s"),)


def test_long_time_gap_is_an_error(path_mode):
    lines = to_lines(make_columns())
    del lines[301:312]                 # 11 rows = 110 ms missing at 100 Hz
    err = error_of(lines)
    assert err.column == "time_s" and err.line == 302
    assert "line 301" in str(err) and "11 samples missing" in str(err) and "0.120 s" in str(err)


def test_time_gap_of_exactly_100_ms_is_filled():
    lines = to_lines(make_columns())
    del lines[301:311]                 # 10 rows = 100 ms
    assert read(lines).n_samples == 800


@pytest.mark.parametrize("rate", [20.0, 2000.0])
def test_rate_out_of_range(rate):
    cols = make_columns(duration=6.0, rate=rate)
    err = error_of(to_lines(cols))
    assert err.column == "time_s" and "sampling rate" in str(err) and "40–1000 Hz" in str(err)


def test_time_in_milliseconds_gets_a_hint():
    cols = make_columns()
    cols["time_s"] = cols["time_s"] * 1000
    err = error_of(to_lines(cols))
    assert "milliseconds" in str(err)


@pytest.mark.parametrize("rate", [40.0, 1000.0])
def test_rate_limits_are_inclusive(rate):
    cols = make_columns(duration=5.5, rate=rate)
    assert abs(read(to_lines(cols)).rate_hz - rate) < 1e-6 * rate


def test_too_short():
    cols = make_columns(duration=4.0)
    err = error_of(to_lines(cols))
    assert "3.99 s long" in str(err) and "at least 5 s" in str(err) and "lines 2–401" in str(err)


def test_single_row():
    lines = to_lines(make_columns())[:2]
    assert "only one data row" in str(error_of(lines))


# -------------------------------------------------------------------------------------- missing samples

@pytest.mark.parametrize("token", ["", "NaN", "nan", "NA", " "])
def test_short_nan_run_is_interpolated(token, path_mode):
    cols = make_columns()
    lines = to_lines(cols)
    for ln in (402, 403, 404):         # rows 400..402, t = 4.00..4.02 s
        set_cell(lines, ln, "thigh_gyr_y", token)
    rec = read(lines)
    y = cols["thigh_gyr_y"]
    want = y[399] + (y[403] - y[399]) * np.arange(1, 4) / 4
    assert np.allclose(rec.thigh_gyr[400:403, 1], want)
    # the other columns are untouched
    assert np.array_equal(rec.thigh_gyr[:, 0], cols["thigh_gyr_x"])
    assert np.array_equal(rec.shank_acc[:, 2], cols["shank_acc_z"])
    assert rec.warnings == (W("input_samples_filled",
                              "interpolated 3 missing samples in column 'thigh_gyr_y' around t=4.000 s"),)


def test_dropped_packet_row_gives_one_warning(path_mode):
    cols = make_columns()
    lines = to_lines(cols)
    lines[500] = lines[500].split(",")[0] + "," * 12     # time kept, all signals empty
    rec = read(lines)
    assert len(rec.warnings) == 1 and rec.warnings[0].code == "input_samples_filled"
    assert "1 missing sample in all signal columns" in rec.warnings[0].text
    assert np.isfinite(rec.shank_gyr).all()


def test_warnings_group_columns_and_list_places():
    cols = make_columns()
    lines = to_lines(cols)
    for ln in (100, 300, 500, 700):
        for c in ("shank_acc_x", "shank_acc_y", "shank_acc_z"):
            set_cell(lines, ln, c, "")
    set_cell(lines, 250, "thigh_gyr_z", "")
    rec = read(lines)
    assert len(rec.warnings) == 2 and {x.code for x in rec.warnings} == {"input_samples_filled"}
    w = [x.text for x in rec.warnings if "shank" in x.text][0]
    assert "4 missing samples in columns shank_acc_x..z" in w and "and 1 more places" in w
    assert any("column 'thigh_gyr_z'" in x.text for x in rec.warnings)


def test_nan_run_of_100_ms_is_filled_101_is_not(path_mode):
    lines = to_lines(make_columns())
    for ln in range(402, 412):         # 10 samples = 100 ms
        set_cell(lines, ln, "shank_gyr_z", "")
    assert [w.code for w in read(lines).warnings] == ["input_samples_filled"]
    set_cell(lines, 412, "shank_gyr_z", "")
    err = error_of(lines)
    assert (err.line, err.column) == (402, "shank_gyr_z")
    assert "11 consecutive missing samples" in str(err) and "lines 402–412" in str(err)


def test_nan_run_next_to_time_gap_counts_together():
    lines = to_lines(make_columns())
    del lines[301:307]                 # 6 rows missing (t=3.00..3.05)
    for ln in range(302, 308):         # + 6 empty cells right after the gap
        set_cell(lines, ln, "thigh_acc_x", "")
    err = error_of(lines)
    assert err.column == "thigh_acc_x" and "12 consecutive" in str(err) and "time gap" in str(err)


def test_missing_at_start_and_end_nearest(path_mode):
    cols = make_columns()
    lines = to_lines(cols)
    for ln in (2, 3, 4):
        set_cell(lines, ln, "thigh_acc_y", "")
    for ln in (800, 801):
        set_cell(lines, ln, "shank_gyr_x", "NaN")
    rec = read(lines)
    assert np.all(rec.thigh_acc[:3, 1] == cols["thigh_acc_y"][3])
    assert np.all(rec.shank_gyr[-2:, 0] == cols["shank_gyr_x"][-3])
    assert any("nearest value at the start" in w.text for w in rec.warnings)
    assert any("nearest value at the end" in w.text for w in rec.warnings)
    assert {w.code for w in rec.warnings} == {"input_samples_filled"}


def test_missing_at_start_too_long():
    lines = to_lines(make_columns())
    for ln in range(2, 14):
        set_cell(lines, ln, "shank_acc_x", "")
    err = error_of(lines)
    assert (err.line, err.column) == (2, "shank_acc_x") and "at the start" in str(err)


def test_column_without_values():
    lines = to_lines(make_columns())
    for ln in range(2, len(lines) + 1):
        set_cell(lines, ln, "thigh_gyr_x", "")
    err = error_of(lines)
    assert err.column == "thigh_gyr_x" and "no values" in str(err)


# ---------------------------------------------------------------------------------------------- units

def test_gyroscope_in_deg_per_s():
    cols = make_columns(gyr_amp=3.0)                    # 3 rad/s swings: fine in rad/s
    assert read(to_lines(cols)).warnings == ()
    for a in "xyz":
        cols[f"thigh_gyr_{a}"] = np.degrees(cols[f"thigh_gyr_{a}"])
    err = error_of(to_lines(cols))
    msg = str(err)
    assert "columns thigh_gyr_x..z" in msg and "deg/s" in msg and "shank" not in msg


def test_accelerometer_in_g_on_both_segments():
    cols = make_columns()
    for seg in ("thigh", "shank"):
        for a in "xyz":
            cols[f"{seg}_acc_{a}"] = cols[f"{seg}_acc_{a}"] / G
    msg = str(error_of(to_lines(cols)))
    assert "columns thigh_acc_x..z" in msg and "columns shank_acc_x..z" in msg and "looks like g" in msg


# ---------------------------------------------------------------------------------------------- truth

def test_truth_round_trip(tmp_path):
    n = 300
    truth = {"time_s": np.arange(n) / 120, "flexion_deg": np.linspace(0, 90, n),
             "varus_deg": np.sin(np.arange(n)), "internal_rotation_deg": -np.cos(np.arange(n))}

    class T:
        pass

    obj = T()
    for k, v in truth.items():
        setattr(obj, k, v)
    p = tmp_path / "truth.csv"
    write_truth_csv(p, obj)
    assert p.read_text().splitlines()[0] == ",".join(TRUTH_COLUMNS)
    back = read_truth_csv(p)
    for k in TRUTH_COLUMNS:
        assert np.array_equal(back[k], truth[k])


# ----------------------------------------------------------------------------- streaming in small blocks
# The reader streams the file in blocks of open_csv._BLOCK_BYTES; with tiny blocks every line end, CRLF
# pair, BOM and multi-byte character is split somewhere, and the result must be that of the default size.

BLOCKS = [1, 2, 3, 7, 64]


def _table(data, allow_cut=True):
    """The table (values, first line, cut) of ``data``, or the text of the error it gives."""
    try:
        t = open_csv._read_table(data, "s.csv", COLUMNS, "session", allow_cut=allow_cut)
    except FormatError as exc:
        return str(exc), exc.line, exc.column
    return t.values, t.first_line, t.cut


def assert_same_as_default(data, monkeypatch, tmp_path=None, allow_cut=True):
    """Every block size gives what the default block size gives, from bytes, a path and a file object."""
    want = _table(data, allow_cut)
    sources = [lambda: data, lambda: io.BytesIO(data)]
    if tmp_path is not None:
        p = tmp_path / "s.csv"
        p.write_bytes(data)
        sources.append(lambda: p)
    for block in BLOCKS:
        monkeypatch.setattr(open_csv, "_BLOCK_BYTES", block)
        for source in sources:
            got = _table(source(), allow_cut)
            if isinstance(want[0], str):
                assert got == want, (block, source())
            else:
                assert not isinstance(got[0], str), (block, got)
                np.testing.assert_array_equal(got[0], want[0])
                assert got[1:] == want[1:], block
    monkeypatch.undo()
    return want


def small_lines(**kw):
    return to_lines(make_columns(duration=0.3, **kw))


@pytest.mark.parametrize("newline", ["\r\n", "\r", "\n"])
def test_blocks_line_ends(newline, monkeypatch, tmp_path):
    want = assert_same_as_default(to_bytes(small_lines(), newline=newline), monkeypatch, tmp_path)
    assert want[0].shape == (30, len(COLUMNS)) and want[2] is None


@pytest.mark.parametrize("block", BLOCKS[1:])
def test_blocks_crlf_split_at_a_block_boundary(block, monkeypatch):
    lines = small_lines()
    # pad the header (names are trimmed) so that its "\r" ends a block and its "\n" starts the next
    lines[0] += " " * ((block - 1 - len(lines[0])) % block)
    data = to_bytes(lines, newline="\r\n")
    i = len(lines[0])                                        # the header's "\r"
    assert i % block == block - 1 and data[i: i + 2] == b"\r\n" and data.count(b"\r\n") == 31
    ref = _table(data)
    monkeypatch.setattr(open_csv, "_BLOCK_BYTES", block)
    got = _table(data)
    np.testing.assert_array_equal(got[0], ref[0])
    assert got[1] == ref[1] == 2
    # and an error still names its physical line (one line end per CRLF, not two)
    set_cell(lines, 25, "shank_acc_x", "bad")
    data = to_bytes(lines, newline="\r\n")
    monkeypatch.undo()
    want = _table(data)
    assert want[1:] == (25, "shank_acc_x")
    monkeypatch.setattr(open_csv, "_BLOCK_BYTES", block)
    assert _table(data) == want


def test_blocks_cr_at_a_block_end_followed_by_a_row(monkeypatch):
    """CR-only line ends: a block-final "\r" held back is a line end of its own when no "\n" follows."""
    lines = small_lines()
    lines[0] += " " * ((63 - len(lines[0])) % 64)
    data = to_bytes(lines, newline="\r")
    i = len(lines[0])
    assert i % 64 == 63 and data[i: i + 1] == b"\r" and data[i + 1: i + 2] not in (b"\r", b"\n")
    want = assert_same_as_default(data, monkeypatch)
    assert want[0].shape[0] == 30


def test_blocks_bom_and_multibyte_characters(monkeypatch, tmp_path):
    cols = make_columns(duration=0.3)
    cols["unité_µs"] = np.zeros(30)
    lines = to_lines(cols, columns=("unité_µs",) + COLUMNS)
    for i in range(1, len(lines)):
        lines[i] = "µé€😀" * (i % 3) + lines[i][lines[i].index(","):]     # 2-, 3- and 4-byte characters
    want = assert_same_as_default(b"\xef\xbb\xbf" + to_bytes(lines, newline="\r\n"), monkeypatch, tmp_path)
    assert want[0].shape == (30, len(COLUMNS))
    np.testing.assert_array_equal(want[0][:, 0], cols["time_s"])
    # a BOM on a file that has no line end at all (the cut row's offset counts the BOM)
    data = b"\xef\xbb\xbf" + ",".join(COLUMNS).encode()
    assert "no data rows" in assert_same_as_default(data, monkeypatch)[0]


def test_blocks_undecodable_bytes_in_an_ignored_column(monkeypatch):
    cols = make_columns(duration=0.3)
    cols["note"] = np.zeros(30)
    data = to_bytes(to_lines(cols, columns=("note",) + COLUMNS)).replace(b"\n0.0,", b"\n\xc3\xff\xe2\x82,")
    assert assert_same_as_default(data, monkeypatch)[0].shape[0] == 30


def test_blocks_trailing_and_inner_blank_lines(monkeypatch, tmp_path):
    lines = small_lines()
    want = assert_same_as_default(to_bytes([""] + lines + ["", "  ", ""]), monkeypatch, tmp_path)
    assert want[0].shape[0] == 30 and want[1] == 3          # a leading blank line moves every row down
    inner = lines[:20] + ["", "  "] + lines[20:]
    want = assert_same_as_default(to_bytes(inner), monkeypatch, tmp_path)
    assert want[1] == 21 and "blank line inside the data" in want[0]
    # blank lines before a last row cut short are inside the data too
    want = assert_same_as_default(to_bytes(inner)[:-20], monkeypatch)
    assert want[1] == 21 and "blank line" in want[0]


def test_blocks_cut_last_row(monkeypatch, tmp_path):
    data = to_bytes(small_lines())
    for k in (20, 200):                                      # the last field, or fields, cut short
        values, first, cut = assert_same_as_default(data[:-k], monkeypatch, tmp_path)
        assert cut is not None and cut.line == 31 and cut.kept == 29 and values.shape[0] == 29
        assert cut.size == len(data) - k and data[cut.start - 1: cut.start] == b"\n"
    # not cut: a last row without a line end but complete, or still as wide as the rows above
    for k in (1, 2):
        values, first, cut = assert_same_as_default(data[:-k], monkeypatch, tmp_path)
        assert cut is None and values.shape[0] == 30
    # every field there, the last one narrower than in every row above: cut (the rows above are read
    # again for their widths, or measured as they go by for a stream that cannot be read again)
    lines = to_lines(make_columns(duration=0.3), fmt=lambda x: f"{x:.6f}")
    data = to_bytes(lines)[:-3]
    values, first, cut = assert_same_as_default(data, monkeypatch, tmp_path)
    assert cut is not None and cut.fields == cut.nf and values.shape[0] == 29

    class Stream(io.RawIOBase):                              # not seekable
        def __init__(self, b):
            self.b = io.BytesIO(b)

        def readable(self):
            return True

        def readinto(self, buf):
            return self.b.readinto(buf)

    for block in BLOCKS:
        monkeypatch.setattr(open_csv, "_BLOCK_BYTES", block)
        assert open_csv._read_table(Stream(data), "s.csv", COLUMNS, "session", allow_cut=True).cut == cut
    # the same without allow_cut: the cut row is a bad row
    want = assert_same_as_default(to_bytes(small_lines())[:-200], monkeypatch, allow_cut=False)
    assert want[1] == 31 and "fields" in want[0]


def test_blocks_file_without_any_line_end(monkeypatch, tmp_path):
    header = ",".join(COLUMNS).encode()
    msg = assert_same_as_default(header, monkeypatch, tmp_path)[0]
    assert "no data rows" in msg and "cut short" in msg
    msg = assert_same_as_default(header[:-3], monkeypatch, tmp_path)[0]     # the header itself cut short
    assert "missing required column" in msg and "its header: it is cut short" in msg
    assert "empty" in assert_same_as_default(b"   ", monkeypatch)[0]


def test_blocks_quoted_fields(monkeypatch, tmp_path):
    cols = make_columns(duration=0.3)
    cols["label"] = np.zeros(30)
    lines = to_lines(cols, columns=COLUMNS + ("label",))
    lines[27] = lines[27].rsplit(",", 1)[0] + ',"walk, slow"'     # one quoted row, late in the file
    set_cell(lines, 5, "thigh_acc_y", '"1.5"')
    want = assert_same_as_default(to_bytes(lines), monkeypatch, tmp_path)
    assert want[0][3, 2] == 1.5
    set_cell(lines, 26, "shank_gyr_x", '"1.5')                      # an open quote runs to the line end
    want = assert_same_as_default(to_bytes(lines), monkeypatch)
    assert want[1] == 26 and "fields" in want[0]


def test_blocks_bad_number_on_a_late_line(monkeypatch, tmp_path):
    lines = small_lines()
    set_cell(lines, 30, "shank_gyr_y", "1.2.3")
    want = assert_same_as_default(to_bytes(lines, newline="\r"), monkeypatch, tmp_path)
    assert want[1:] == (30, "shank_gyr_y") and "'1.2.3'" in want[0]
    set_cell(lines, 30, "shank_gyr_y", "inf")
    want = assert_same_as_default(to_bytes(lines, newline="\r\n"), monkeypatch, tmp_path)
    assert want[1:] == (30, "shank_gyr_y") and "infinite" in want[0]


def test_blocks_many_chunks_and_rows_shorter_than_estimated(monkeypatch):
    """Chunks across many blocks; rows much shorter after the first chunk than in it (the preallocated
    rows fall short and a second array is joined), and the same with a stream of unknown size."""
    monkeypatch.setattr(open_csv, "_CHUNK_ROWS", 7)
    cols = make_columns(duration=3.0)
    lines = to_lines(cols)
    for i in range(20, len(lines)):
        lines[i] = ",".join(["1"] * len(COLUMNS))
    data = to_bytes(lines)
    ref = _table(data)
    assert ref[0].shape == (300, len(COLUMNS))
    np.testing.assert_array_equal(ref[0][:10, 0], cols["time_s"][:10])
    for block in (64, 1000):
        monkeypatch.setattr(open_csv, "_BLOCK_BYTES", block)
        for source in (data, io.BytesIO(data)):
            got = _table(source)
            np.testing.assert_array_equal(got[0], ref[0])


def test_file_objects_are_read_in_blocks_and_left_at_the_end(monkeypatch):
    data = to_bytes(to_lines(make_columns(duration=0.3), fmt=lambda x: f"{x:.6f}"))[:-3]
    sizes = []

    class Recording(io.BytesIO):
        def read(self, n=-1):
            sizes.append(n)
            return super().read(n)

    monkeypatch.setattr(open_csv, "_BLOCK_BYTES", 100)
    f = Recording(data)
    table = open_csv._read_table(f, "s.csv", COLUMNS, "session", allow_cut=True)
    assert table.cut is not None                      # read twice: the widths of the rows above
    assert sizes and all(0 < n <= 100 for n in sizes)
    assert f.tell() == len(data)
    # a text-mode file object: its text is UTF-8 encoded block by block
    text = "\ufeff" + to_bytes(small_lines()).decode()
    got = open_csv._read_table(io.StringIO(text), "s.csv", COLUMNS, "session")
    np.testing.assert_array_equal(got.values, _table(to_bytes(small_lines()))[0])
