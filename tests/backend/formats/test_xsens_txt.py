"""MT Manager text exports: every copied version and delimiter, pairing, counter wrap, holes, bad input.

Expected values come from the file text itself (an independent split of the lines in the test helpers),
plus a few literal spot checks copied from the files by eye.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from xsens_helpers import OSIM, SHANK_TXT, THIGH_TXT, Export

from backend.formats.errors import FormatError
from backend.formats.xsens_txt import device_id_from_name, read_xsens_txt, read_xsens_txt_pair

ACC_GYR = ("Acc_X", "Acc_Y", "Acc_Z", "Gyr_X", "Gyr_Y", "Gyr_Z")

# file → (MT Manager version, delimiter, rate from the file (None: must be given), signals, rows, first counter)
FILES = {
    "MT_012005D6_031-000_00B421AF.txt": ("4.x", "\t", 100.0, ("Acc", "Gyr"), 3369, 3583),
    "MT_012005D6_031-000_00B4227B.txt": ("4.x", "\t", 100.0, ("Acc", "Gyr"), 3369, 3583),
    "MT46_01-000_00B42D4D.txt": ("4.6", "\t", 100.0, ("Acc", "Gyr"), 5, 4097),
    "MT46_01-000_00B42D4E.txt": ("4.6", "\t", 100.0, ("Acc", "Gyr"), 5, 4097),
    "test1_00B421E6.txt": ("4.x", "\t", 100.0, ("Acc", "Gyr"), 3, 20117),
    "MT_01200454_000-000_00B40DE4.txt": ("2019.2", "\t", None, ("Acc", "Gyr"), 4, 3027),
    "MT_01200312-002-000_00B474BA.txt": ("2020.0.2", "\t", None, ("Acc",), 5, 1330),
    "MT2022_ACC_00B42D4B.txt": ("2022.2", "\t", None, ("Acc",), 5, 51400),
    "MT2022_ACC_GYRO_ROT_ALL_TAB_NAN_00B42D4B.txt": ("2022.2", "\t", None, ("Acc", "Gyr"), 5, 51400),
    "MT2022_ACC_GYRO_ROT_EULER_TAB_00B42D4F.txt": ("2022.2", "\t", None, ("Acc", "Gyr"), 5, 51400),
    "MT2022_ACC_GYRO_ROT_MAT_COMMA_00B42D4B.txt": ("2022.2", ",", None, ("Acc", "Gyr"), 5, 51400),
    "MT2022_ACC_GYRO_ROT_MAT_SEMICOLON_00B42D4B.txt": ("2022.2", ";", None, ("Acc", "Gyr"), 5, 51400),
    "MT2022_ACC_GYRO_ROT_MAT_SPACE_00B42D4B.txt": ("2022.2", " ", None, ("Acc", "Gyr"), 5, 51400),
}


def _expected(ex: Export, col: str) -> np.ndarray:
    vals = []
    for v in ex.column(col):
        v = v.strip()
        vals.append(math.nan if v in ("", "NaN") else float(v))
    return np.array(vals)


@pytest.mark.parametrize("fname", sorted(FILES))
def test_every_copied_export_parses_with_its_columns_rate_and_values(fname):
    version, delim, rate, signals, n, first = FILES[fname]
    path = OSIM / fname
    ex = Export(path)
    assert ex.delim == delim                     # the test helper agrees on what the file is
    tab = read_xsens_txt(path, rate_hz=None if rate else 100.0, need=("Acc",))
    assert tab.n == n == len(ex.rows)
    assert tab.counter[0] == first
    np.testing.assert_array_equal(tab.counter, first + np.arange(n))      # no gaps in these files
    assert tab.rate_hz == 100.0
    assert tab.rate_source == ("'Update Rate: 100.0Hz' in the header" if rate else "given with --rate")
    assert tab.signals == signals
    assert tab.device_id == fname[:-4].rsplit("_", 1)[1]
    assert tab.lines[0] == ex.first_data_line
    for j, c in enumerate(ACC_GYR):
        if c[:3] in signals:
            np.testing.assert_array_equal(tab.values[:, j], _expected(ex, c), err_msg=c)
        else:
            assert np.isnan(tab.values[:, j]).all()
    if version.startswith("20"):
        assert tab.header["MT Manager version"] == {"2019.2": "2019.2.0", "2020.0.2": "2020.0.2",
                                                    "2022.2": "2022.2.0"}[version]
        assert tab.header["DeviceId"] == tab.device_id


def test_spot_values_copied_from_the_files():
    # 4.x, zero-padded counter 03583, 14 empty time/UTC fields before Acc_X
    t = read_xsens_txt(SHANK_TXT)
    assert t.counter[0] == 3583 and t.counter[-1] == 6951
    np.testing.assert_array_equal(t.values[0], [3.030769, 5.254238, -7.714005, 0.005991, -0.032133, 0.022713])
    np.testing.assert_array_equal(t.values[-1, :3], [2.657654, 5.012634, -7.581414])
    # the four 2022 delimiters hold the same rows (the tab file has NaN in Acc_X of row 1)
    tabs = {d: read_xsens_txt(OSIM / f"MT2022_ACC_GYRO_ROT_MAT_{d}_00B42D4B.txt", rate_hz=100)
            for d in ("COMMA", "SEMICOLON", "SPACE")}
    for t in tabs.values():
        np.testing.assert_array_equal(t.values[0], [0.074225, -0.040975, 9.922524, 0.003078, 0.004280, 0.002706])
        np.testing.assert_array_equal(t.values[4, 5], -0.001358)
    nan = read_xsens_txt(OSIM / "MT2022_ACC_GYRO_ROT_ALL_TAB_NAN_00B42D4B.txt", rate_hz=100)
    assert math.isnan(nan.values[0, 0])
    np.testing.assert_array_equal(nan.values[1:], tabs["COMMA"].values[1:])
    # 2019.2: no time columns at all
    t = read_xsens_txt(OSIM / "MT_01200454_000-000_00B40DE4.txt", rate_hz=100)
    np.testing.assert_array_equal(t.values[3], [8.995800, 1.475525, 4.152163, 0.172154, -0.124959, 0.326588])


def test_units_are_si_on_the_real_pair():
    for path in (SHANK_TXT, THIGH_TXT):
        t = read_xsens_txt(path)
        acc, gyr = t.values[:, :3], t.values[:, 3:]
        # m/s²: the first second is the subject standing still
        assert abs(np.median(np.linalg.norm(acc[:100], axis=1)) - 9.81) < 0.15
        assert np.median(np.linalg.norm(gyr[:100], axis=1)) < 0.1     # rad/s (deg/s would be ≈ 57× larger)
        assert 1.0 < np.abs(gyr).max() < 20.0                           # the trial moves: rad/s range


def test_device_id_from_name():
    assert device_id_from_name("MT_012005D6_031-000_00B421AF.txt") == "00B421AF"
    assert device_id_from_name("/a/b/MT_012005D6-000_sit_to_stand-000_00b421ed.txt") == "00B421ED"
    assert device_id_from_name("walk_thigh.txt") is None


def test_rate_from_the_header_from_sample_time_fine_or_given(tmp_path):
    f = OSIM / "MT_01200454_000-000_00B40DE4.txt"
    with pytest.raises(FormatError) as e:
        read_xsens_txt(f)
    assert "--rate" in str(e.value) and "2019.2.0" in str(e.value) and e.value.file == str(f)
    assert read_xsens_txt(f, rate_hz=120).rate_hz == 120
    # SampleTimeFine in 10 kHz ticks, +50 per packet → 200 Hz (2022 file without an update rate)
    ex = Export(OSIM / "MT2022_ACC_GYRO_ROT_MAT_COMMA_00B42D4B.txt")
    ex.set_column("SampleTimeFine", [str(1_000_000 + 50 * i) for i in range(len(ex.rows))])
    t = read_xsens_txt(ex.write(tmp_path / "stf_00B42D4B.txt"))
    assert t.rate_hz == pytest.approx(200.0) and t.rate_source == "SampleTimeFine steps"
    # an unreadable update rate counts as none
    p = tmp_path / "unknown_00B42D4D.txt"
    p.write_text((OSIM / "MT46_01-000_00B42D4D.txt").read_text().replace("100.0Hz", "Unknown"))
    with pytest.raises(FormatError, match="'Update Rate: Unknown'.*--rate"):
        read_xsens_txt(p)
    assert read_xsens_txt(p, rate_hz=75).rate_hz == 75
    # a --rate that contradicts the file is refused
    with pytest.raises(FormatError, match="100 Hz.*but 60 Hz was given"):
        read_xsens_txt(SHANK_TXT, rate_hz=60)
    assert read_xsens_txt(SHANK_TXT, rate_hz=100).rate_hz == 100


def test_crlf_and_bom_read_the_same(tmp_path):
    ref = read_xsens_txt(OSIM / "MT46_01-000_00B42D4D.txt")
    raw = (OSIM / "MT46_01-000_00B42D4D.txt").read_bytes()
    for variant, data in (("crlf", raw.replace(b"\n", b"\r\n")), ("bom", b"\xef\xbb\xbf" + raw),
                          ("utf16", raw.decode().encode("utf-16"))):
        p = tmp_path / f"{variant}_00B42D4D.txt"
        p.write_bytes(data)
        t = read_xsens_txt(p)
        np.testing.assert_array_equal(t.values, ref.values, err_msg=variant)
        np.testing.assert_array_equal(t.counter, ref.counter)
        assert t.rate_hz == 100.0


# ----------------------------------------------------------------------------------------------------
# pairing
# ----------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def pair():
    return read_xsens_txt_pair([SHANK_TXT, THIGH_TXT], thigh_id="00B4227B", shank_id="00B421AF")


def test_pair_by_device_id_matches_sample_by_sample(pair):
    thigh, shank = read_xsens_txt(THIGH_TXT), read_xsens_txt(SHANK_TXT)
    assert pair.n_samples == 3369
    np.testing.assert_allclose(pair.time_s, np.arange(3369) / 100.0, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(pair.thigh_acc, thigh.values[:, :3])
    np.testing.assert_array_equal(pair.thigh_gyr, thigh.values[:, 3:])
    np.testing.assert_array_equal(pair.shank_acc, shank.values[:, :3])
    np.testing.assert_array_equal(pair.shank_gyr, shank.values[:, 3:])
    assert pair.warnings == ()
    assert "00B4227B" in pair.source.split(" + ")[0]


def test_pair_other_ways_to_choose(pair):
    by_files = read_xsens_txt_pair(thigh=THIGH_TXT, shank=SHANK_TXT)
    lower_case_one_id = read_xsens_txt_pair([THIGH_TXT, SHANK_TXT], shank_id="00b421af")
    for r in (by_files, lower_case_one_id):
        np.testing.assert_array_equal(r.thigh_acc, pair.thigh_acc)
        np.testing.assert_array_equal(r.shank_gyr, pair.shank_gyr)
    swapped = read_xsens_txt_pair([SHANK_TXT, THIGH_TXT], thigh_id="00B421AF", shank_id="00B4227B")
    np.testing.assert_array_equal(swapped.thigh_acc, pair.shank_acc)


def test_pair_refuses_to_guess_or_to_pick_a_missing_id():
    with pytest.raises(FormatError, match="say which sensor is on the thigh"):
        read_xsens_txt_pair([THIGH_TXT, SHANK_TXT])
    with pytest.raises(FormatError, match="no file for the thigh sensor '00B40000'"):
        read_xsens_txt_pair([THIGH_TXT, SHANK_TXT], thigh_id="00B40000", shank_id="00B421AF")
    with pytest.raises(FormatError, match="one sensor per file"):
        read_xsens_txt_pair([THIGH_TXT], thigh_id="00B4227B")


def _shifted_counters(path, tmp_path, start, name=None, rows=None, pad=True):
    """The export with PacketCounter rewritten to start at ``start`` (mod 2^16), optionally cut to rows."""
    ex = Export(path)
    if rows is not None:
        ex.rows = ex.rows[rows]
    fmt = "{:05d}" if pad else "{}"
    ex.set_column("PacketCounter", [fmt.format((start + i) % 65536) for i in range(len(ex.rows))])
    return ex.write(tmp_path / (name or path.name))


def test_wrap_around_of_the_16_bit_counter(tmp_path, pair):
    # counters run 64536 … 65535, 0 … 2368: the wrap is at row 1000 of 3369
    t = _shifted_counters(THIGH_TXT, tmp_path, 64536)
    s = _shifted_counters(SHANK_TXT, tmp_path, 64536, pad=False)
    r = read_xsens_txt_pair(thigh=t, shank=s)
    assert r.n_samples == 3369 and r.warnings == ()
    np.testing.assert_array_equal(r.thigh_acc, pair.thigh_acc)
    np.testing.assert_array_equal(r.shank_gyr, pair.shank_gyr)
    # the shank file starts after the wrap (counter 100), the thigh before it: aligned across the wrap
    s2 = _shifted_counters(SHANK_TXT, tmp_path, 64536 + 1100, name="late_00B421AF.txt", rows=slice(1100, None))
    r2 = read_xsens_txt_pair(thigh=t, shank=s2)
    assert r2.n_samples == 3369 - 1100
    np.testing.assert_array_equal(r2.thigh_acc, pair.thigh_acc[1100:])
    np.testing.assert_array_equal(r2.shank_acc, pair.shank_acc[1100:])
    assert any(w.code == "input_trimmed" and "left out: the thigh sensor's first 1100 samples (11.0 s)." in w.text
               for w in r2.warnings), r2.warnings


def test_only_the_overlap_is_kept(tmp_path, pair):
    s = _shifted_counters(SHANK_TXT, tmp_path, 3583 + 200, name="late_00B421AF.txt", rows=slice(200, 3000))
    r = read_xsens_txt_pair(thigh=THIGH_TXT, shank=s)
    assert r.n_samples == 2800
    np.testing.assert_array_equal(r.thigh_gyr, pair.thigh_gyr[200:3000])
    np.testing.assert_array_equal(r.shank_gyr, pair.shank_gyr[200:3000])
    w = [x for x in r.warnings if x.code == "input_trimmed"]
    assert len(w) == 1 and w[0].text == ("Only the 28.0 s both sensors recorded are analysed; left out: the thigh "
                                         "sensor's first 200 samples and last 369 samples (5.7 s)."), w
    assert "shank" not in w[0].text and " 0 " not in w[0].text           # a sensor that lost nothing is not named


def test_short_hole_is_interpolated_with_a_warning(tmp_path, pair):
    ex = Export(THIGH_TXT)
    del ex.rows[1000:1005]                             # packets 4583–4587: 5 samples, 50 ms
    ex.rows[2000][ex.col("Gyr_Y")] = ""                # one empty cell elsewhere
    t = ex.write(tmp_path / THIGH_TXT.name)
    r = read_xsens_txt_pair(thigh=t, shank=SHANK_TXT)
    assert r.n_samples == 3369
    w = [x for x in r.warnings if x.text.startswith("Thigh")]
    assert len(w) == 1 and w[0].text.startswith(
        f"Thigh sensor ({THIGH_TXT.name}): 6 of 3369 samples (0.2 %) were missing and were filled in"), w
    assert "the longest gap is 5 samples (50 ms)" in w[0].text and "4583–4587" in w[0].text, w
    assert w[0].code == "input_samples_filled"          # 50 ms is not yet "long" (backend/formats/filled.py)
    assert str(tmp_path) not in w[0].text                # the file's name, not where it is
    # linear between the neighbours, the rest untouched
    a, b = pair.thigh_acc[999], pair.thigh_acc[1005]
    for k in range(1, 6):
        np.testing.assert_allclose(r.thigh_acc[999 + k], a + (b - a) * k / 6, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(r.thigh_acc[:1000], pair.thigh_acc[:1000])
    np.testing.assert_array_equal(r.thigh_acc[1005:], pair.thigh_acc[1005:])
    # the empty Gyr_Y cell (row 2000 after the deletion = sample 2005) is filled, its neighbours kept
    j = 2005
    assert r.thigh_gyr[j, 1] == pytest.approx(0.5 * (pair.thigh_gyr[j - 1, 1] + pair.thigh_gyr[j + 1, 1]))
    np.testing.assert_array_equal(r.thigh_gyr[j, [0, 2]], pair.thigh_gyr[j, [0, 2]])
    np.testing.assert_array_equal(r.shank_acc, pair.shank_acc)


def test_a_gap_over_50_ms_or_a_tenth_filled_is_the_loud_warning(tmp_path):
    """Issue 14.7: the share filled and the longest gap, per sensor; over 50 ms (half the fill limit) or 10 %
    of a sensor's samples filled is ``input_mostly_filled``, which says the filled parts are not measured."""
    ex = Export(THIGH_TXT)
    del ex.rows[1000:1006]                             # 6 samples, 60 ms
    r = read_xsens_txt_pair(thigh=ex.write(tmp_path / THIGH_TXT.name), shank=SHANK_TXT)
    w = [x for x in r.warnings if x.code.startswith("input_") and "filled" in x.text]
    assert [x.code for x in w] == ["input_mostly_filled"], r.warnings
    assert "6 of 3369 samples (0.2 %)" in w[0].text and "the longest gap is 6 samples (60 ms)" in w[0].text
    assert "interpolated, not measured" in w[0].text, w
    # many short holes: every third shank sample missing (33 %), each hole one sample (10 ms)
    ex = Export(SHANK_TXT)
    for k in range(300, 3300, 3):
        ex.rows[k][ex.col("Acc_X")] = ""
    r = read_xsens_txt_pair(thigh=THIGH_TXT, shank=ex.write(tmp_path / SHANK_TXT.name))
    w = [x for x in r.warnings if "filled" in x.text]
    assert [x.code for x in w] == ["input_mostly_filled"], r.warnings
    assert w[0].text.startswith(f"Shank sensor ({SHANK_TXT.name}): 1000 of 3369 samples (30 %) were missing")
    assert "the longest gap is 1 sample (10 ms)" in w[0].text, w


def test_long_hole_is_refused_with_the_missing_counters(tmp_path):
    ex = Export(THIGH_TXT)
    first = ex.first_data_line
    del ex.rows[1000:1011]                             # 11 samples = 110 ms > 100 ms
    t = ex.write(tmp_path / THIGH_TXT.name)
    with pytest.raises(FormatError) as e:
        read_xsens_txt_pair(thigh=t, shank=SHANK_TXT)
    msg = str(e.value)
    assert "packets 04583–04593 are missing" in msg or "packets 4583–4593 are missing" in msg, msg
    assert "110 ms" in msg and "thigh" in msg
    assert e.value.file == str(t) and e.value.line == first + 1000
    # a run of empty values in the rows (20 samples) is refused too
    ex = Export(SHANK_TXT)
    for r in ex.rows[500:520]:
        r[ex.col("Acc_Z")] = ""
    s = ex.write(tmp_path / SHANK_TXT.name)
    with pytest.raises(FormatError) as e:
        read_xsens_txt_pair(thigh=THIGH_TXT, shank=s)
    assert "have no values" in str(e.value) and "200 ms" in str(e.value)
    assert e.value.line == first + 520


# ----------------------------------------------------------------------------------------------------
# the malformed-file corpus (made from the good files)
# ----------------------------------------------------------------------------------------------------

def _truncated_mid_row(tmp_path):
    text = THIGH_TXT.read_text()
    cut = text.rindex("\n", 0, len(text) // 2) + 40        # 40 characters into a row halfway down
    p = tmp_path / THIGH_TXT.name
    p.write_text(text[:cut])
    return p, text[:cut].count("\n") + 1


def test_truncated_file_keeps_its_complete_rows_and_names_its_last_line(tmp_path):
    """Cut mid-row (issue 15.15): the complete rows are read, the cut one is left out with a warning that names
    the file by its base name and the line (more cuts in test_truncated.py)."""
    p, last = _truncated_mid_row(tmp_path)
    table = read_xsens_txt(p)
    (w,) = table.warnings
    assert w.code == "input_truncated" and table.cut.line == last
    assert w.text.startswith(f"{p.name} is cut off in the middle of line {last}, at byte offset ")
    assert str(tmp_path) not in w.text
    assert table.n == last - 7 and int(table.lines[-1]) == last - 1       # 5 '//' lines and the column header
    # cut inside the '//' header block, and right after the column header
    lines = THIGH_TXT.read_text().split("\n")
    for keep, words in ((3, "ends inside the '//' header"), (6, "no data rows")):
        q = tmp_path / f"cut{keep}_00B4227B.txt"
        q.write_text("\n".join(lines[:keep]) + "\n")
        with pytest.raises(FormatError, match=words) as e:
            read_xsens_txt(q)
        assert e.value.line == keep


@pytest.mark.parametrize("drop, words", [
    (("Acc_", "Gyr_", "Mag_"), "no accelerometer (Acc_X..Z) or gyroscope (Gyr_X..Z) columns; found PacketCounter"),
    (("Gyr_",), "no gyroscope columns: Gyr_X, Gyr_Y, Gyr_Z"),
    (("Acc_Z",), "missing column: Acc_Z"),
    (("Acc_", "Gyr_", "Mat"), "magnetometer data (Mag_X..Z) but no accelerometer"),
])
def test_header_without_acc_or_gyr(tmp_path, drop, words):
    p = Export(THIGH_TXT).drop_columns(drop).write(tmp_path / THIGH_TXT.name)
    with pytest.raises(FormatError) as e:
        read_xsens_txt(p)
    assert words in str(e.value), str(e.value)
    assert e.value.line == 6 and e.value.file == str(p)


def test_mag_only_file_of_the_2019_version(tmp_path):
    p = Export(OSIM / "MT_01200454_000-000_00B40DE4.txt").drop_columns(("Acc_", "Gyr_", "Mat")).write(
        tmp_path / "mag_00B40DE4.txt")
    with pytest.raises(FormatError, match="magnetometer data") as e:
        read_xsens_txt(p, rate_hz=100)
    assert e.value.line == 13


def test_same_sensor_twice(tmp_path):
    with pytest.raises(FormatError, match="same file"):
        read_xsens_txt_pair(thigh=THIGH_TXT, shank=THIGH_TXT)
    copy = tmp_path / "copy-000_00B4227B.txt"                 # another name, same device id
    copy.write_bytes(THIGH_TXT.read_bytes())
    with pytest.raises(FormatError, match=r"same sensor \(device 00B4227B\)") as e:
        read_xsens_txt_pair(thigh=THIGH_TXT, shank=copy)
    assert e.value.file == str(copy)
    with pytest.raises(FormatError, match="2 files are from the thigh sensor"):
        read_xsens_txt_pair([THIGH_TXT, copy, SHANK_TXT], thigh_id="00B4227B", shank_id="00B421AF")
    renamed = tmp_path / "renamed_00B40001.txt"                # renamed to another id: identical data
    renamed.write_bytes(THIGH_TXT.read_bytes())
    with pytest.raises(FormatError, match="identical data"):
        read_xsens_txt_pair(thigh=THIGH_TXT, shank=renamed)


def test_non_overlapping_files(tmp_path):
    s = _shifted_counters(SHANK_TXT, tmp_path, 3583 + 5000)
    with pytest.raises(FormatError) as e:
        read_xsens_txt_pair(thigh=THIGH_TXT, shank=s)
    msg = str(e.value)
    assert "do not overlap" in msg and "packets 3583–6951" in msg and "packets 08583–11951" not in msg
    assert "packets 8583–11951" in msg and e.value.file == str(s)
    # overlapping for less than 5 s
    s = _shifted_counters(SHANK_TXT, tmp_path, 3583 + 3000, name="short_00B421AF.txt")
    with pytest.raises(FormatError, match="overlap for only 3.68 s"):
        read_xsens_txt_pair(thigh=THIGH_TXT, shank=s)


@pytest.mark.parametrize("make, words", [
    (lambda p: p.write_text("time_s,thigh_acc_x\n0,1\n"), "not an Xsens MT Manager text export"),
    (lambda p: p.write_text("// Start Time: Unknown\nfoo\tbar\n1\t2\n"), "no PacketCounter column"),
    (lambda p: p.write_bytes(b"\xfa\xff\x0d\x00\x01\x02"), "binary Xbus data"),
    (lambda p: p.write_bytes(b""), "empty"),
    (lambda p: p.write_text((OSIM / "LICENSE.txt").read_text()), "not an Xsens MT Manager text export"),
])
def test_not_an_xsens_export(tmp_path, make, words):
    p = tmp_path / "x_00B40001.txt"
    make(p)
    with pytest.raises(FormatError, match=words) as e:
        read_xsens_txt(p)
    assert e.value.file == str(p)


@pytest.mark.parametrize("edit, words, line", [
    (lambda ex: ex.rows[10].__setitem__(ex.col("Acc_Y"), "9.1.2"), "not a number: '9.1.2'", 17),
    (lambda ex: ex.rows[10].__setitem__(ex.col("PacketCounter"), ""), "packet counter has no value", 17),
    (lambda ex: ex.rows[10].__setitem__(ex.col("PacketCounter"), "03592"),
     "PacketCounter 3592 repeats .also on line 16", 17),
    (lambda ex: ex.rows.__setitem__(10, ex.rows[10][:5]), "row has 5 fields", 17),
    (lambda ex: ex.rows.__setitem__(slice(10, 12), [ex.rows[11], ex.rows[10]]), "3593 follows 3594 on line 17", 18),
    (lambda ex: ex.rows[10].__setitem__(ex.col("Gyr_X"), "inf"), "infinite value", 17),
])
def test_bad_rows_name_the_line_and_column(tmp_path, edit, words, line):
    ex = Export(THIGH_TXT)
    edit(ex)
    p = ex.write(tmp_path / THIGH_TXT.name)
    with pytest.raises(FormatError, match=words) as e:
        read_xsens_txt(p)
    assert e.value.line == line, str(e.value)


def test_units_wrong_are_refused_for_the_pair(tmp_path):
    ex = Export(SHANK_TXT)
    j = ex.col("Gyr_X")
    for r in ex.rows:
        for k in range(3):
            r[j + k] = repr(float(r[j + k]) * 180 / math.pi)
    s = ex.write(tmp_path / SHANK_TXT.name)
    with pytest.raises(FormatError, match="shank sensor: gyroscope .* deg/s") as e:
        read_xsens_txt_pair(thigh=THIGH_TXT, shank=s)
    assert e.value.file == str(s)
