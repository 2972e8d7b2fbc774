"""Helpers shared by the Xsens reader tests: the copied example files and ways to rewrite them.

The malformed files of the tests are made here from the good copies in ``tests/data/xsens/`` (never from
``../shared``), by editing the text the way a broken export would look.
"""

from __future__ import annotations

from pathlib import Path

DATA = Path(__file__).resolve().parents[2] / "data" / "xsens"
OSIM = DATA / "opensim-core"
DOT = DATA / "xsens-dot"
SHANK_TXT = OSIM / "MT_012005D6_031-000_00B421AF.txt"     # OpenSim's test: 00B421AF = shank
THIGH_TXT = OSIM / "MT_012005D6_031-000_00B4227B.txt"     # 00B4227B = thigh
THIGH_DOT = DOT / "LFemur_20210820_202113_831.csv"         # DeviceTag zdt
SHANK_DOT = DOT / "LTibia_20210820_202113_811.csv"         # DeviceTag zxt
DOT_RATE = DATA / "imt-knee-tracking2"                      # "Rate Quantities" mode, a real knee
THIGH_DOT_RATE = DOT_RATE / "femur.csv"                     # DeviceTag Femur
SHANK_DOT_RATE = DOT_RATE / "tibia.csv"                     # DeviceTag Tibia


class Export:
    """An MT Manager export split into its ``//`` header lines, column names and rows of fields."""

    def __init__(self, path: Path) -> None:
        text = path.read_text(encoding="utf-8")
        lines = text.split("\n")
        if lines and lines[-1] == "":
            lines.pop()
        self.header = [ln for ln in lines if ln.startswith("//")]
        body = [ln for ln in lines if not ln.startswith("//")]
        self.delim = "\t"
        for d in ("\t", ",", ";"):
            if d in body[0]:
                self.delim = d
                break
        else:
            self.delim = " "
        self.names = body[0].split(self.delim)
        self.rows = [ln.split(self.delim) for ln in body[1:]]
        self.name = path.name

    @property
    def first_data_line(self) -> int:
        """Physical line (1-based) of the first data row."""
        return len(self.header) + 2

    def col(self, name: str) -> int:
        return self.names.index(name)

    def column(self, name: str) -> list[str]:
        j = self.col(name)
        return [r[j] for r in self.rows]

    def set_column(self, name: str, values) -> Export:
        j = self.col(name)
        for r, v in zip(self.rows, values, strict=True):
            r[j] = v
        return self

    def drop_columns(self, prefixes: tuple[str, ...]) -> Export:
        keep = [j for j, n in enumerate(self.names) if not n.startswith(prefixes)]
        self.names = [self.names[j] for j in keep]
        self.rows = [[r[j] for j in keep] for r in self.rows]
        return self

    def text(self, newline: str = "\n") -> str:
        lines = self.header + [self.delim.join(self.names)] + [self.delim.join(r) for r in self.rows]
        return newline.join(lines) + newline

    def write(self, path: Path, newline: str = "\n") -> Path:
        path.write_bytes(self.text(newline).encode("utf-8"))
        return path
