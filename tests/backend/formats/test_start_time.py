"""When a recording started, read from the files (issue 14.10): the DOT StartTime header, the MT Manager
UTC columns or Start Time header, the .mtb Configuration; None (shown as "Uploaded") when a file says none."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta, timezone
from pathlib import Path

from backend.formats.detect import read_recording
from backend.formats.start_time import configuration_time, dot_start_time, parse_stamp, txt_start_time, zone_of

XSENS = Path(__file__).resolve().parents[2] / "data" / "xsens"
DOT = XSENS / "xsens-dot"
MTW = XSENS / "opensim-core"
UTC = UTC


def test_dot_start_time_with_its_zone_is_read_in_utc():
    # "StartTime: ,2021-08-20_20:21:13_829 GMT+8" → 12:21:13.829 UTC
    assert dot_start_time(DOT / "LFemur_20210820_202113_831.csv") == datetime(2021, 8, 20, 12, 21, 13, 829000, UTC)
    rec = read_recording([DOT / "LTibia_20210820_202113_811.csv", DOT / "LFemur_20210820_202113_831.csv"],
                         thigh_id="zdt")
    # a pair: the earlier of the two starts
    assert rec.recorded_at == datetime(2021, 8, 20, 12, 21, 13, 804000, UTC)


def test_mt_manager_export_with_start_time_unknown_says_none():
    assert txt_start_time(MTW / "MT_012005D6_031-000_00B4227B.txt") is None
    rec = read_recording([MTW / "MT_012005D6_031-000_00B4227B.txt", MTW / "MT_012005D6_031-000_00B421AF.txt"],
                         thigh_id="00B4227B")
    assert rec.recorded_at is None


def test_mt_manager_valid_utc_columns_win_and_invalid_ones_are_ignored(tmp_path):
    head = "// Start Time: Unknown\nPacketCounter\tUTC_Nano\tUTC_Year\tUTC_Month\tUTC_Day\tUTC_Hour\tUTC_Minute" \
           "\tUTC_Second\tUTC_Valid\tAcc_X\n"
    good = tmp_path / "good.txt"
    good.write_text(head + "1\t250000000\t2023\t5\t17\t9\t3\t7\t7\t0.1\n")
    assert txt_start_time(good) == datetime(2023, 5, 17, 9, 3, 7, 250000, UTC)
    invalid = tmp_path / "invalid.txt"           # UTC_Valid without bit 2: the clock was never set
    invalid.write_text(head + "1\t0\t2023\t5\t17\t9\t3\t7\t3\t0.1\n")
    assert txt_start_time(invalid) is None
    header = tmp_path / "header.txt"
    header.write_text("// Start Time: 2022-01-02T03:04:05+01:00\nPacketCounter\tAcc_X\n1\t0.1\n")
    assert txt_start_time(header) == datetime(2022, 1, 2, 2, 4, 5, tzinfo=UTC)


def test_stamps_without_a_known_single_offset_give_none_rather_than_a_wrong_hour():
    assert parse_stamp("2021-08-20_20:21:13_829 GMT-05:30") == datetime(2021, 8, 21, 1, 51, 13, 829000, UTC)
    assert parse_stamp("2021-08-20_20:21:13 CEST") == datetime(2021, 8, 20, 18, 21, 13, tzinfo=UTC)
    for ambiguous in ("2021-08-20_20:21:13 CST", "2021-08-20_20:21:13 IST", "2021-08-20_20:21:13",
                      "2021-08-20T20:21:13", "2021-13-40_20:21:13 UTC", "yesterday"):
        assert parse_stamp(ambiguous) is None, ambiguous
    assert zone_of("GMT+8") == timezone(timedelta(hours=8)) and zone_of("+15") is None


def test_mtb_configuration_time_is_local_and_zero_means_unknown():
    local = datetime(2024, 3, 1, 14, 5, 6, 70000).astimezone()
    assert configuration_time("20240301", "14050607") == local.astimezone(UTC)
    assert configuration_time("00000000", "00000000") is None
    assert configuration_time("20241399", "14050607") is None
