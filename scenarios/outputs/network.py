"""``hev-acc net``: a road file's SUMO network written for the user, under the rules of
`scenarios.outputs.files` (a file the command did not write is never replaced)."""

from __future__ import annotations

from pathlib import Path

from sumo_nets.road import read_road_csv


def write_network_file(
    csv_path: Path, out: Path, *, lanes: int, speed_limit_mps: float, overwrite: bool = False
) -> Path:
    """``hev-acc net``: a road CSV's network (built or from the cache) copied to ``out``.

    ``out`` must not exist, or be a network this command wrote (``overwrite``); the
    copy carries `FILE_MARKER` on its second line and is written atomically.
    """
    from scenarios.outputs.files import FILE_MARKER, atomic_write, check_output_file
    from sumo_nets.netbuild import build_network

    target = check_output_file(out, overwrite=overwrite)
    road = read_road_csv(csv_path)
    built = build_network(road, lanes=lanes, speed_limit_mps=speed_limit_mps)

    def copy_marked(tmp: Path) -> None:
        with open(built, encoding="utf-8") as src, open(tmp, "w", encoding="utf-8") as dst:
            first = src.readline()
            if first.startswith("<?xml"):
                dst.write(first)
                dst.write(FILE_MARKER + "\n")
            else:
                dst.write(FILE_MARKER + "\n")
                dst.write(first)
            for line in src:
                dst.write(line)

    return atomic_write(target, copy_marked)
