"""Roads from data and SUMO networks built from them.

`sumo_nets.road` reads and describes road profiles (no SUMO needed);
`sumo_nets.netbuild` runs netconvert (SUMO is imported only when it runs).
"""

from __future__ import annotations

from sumo_nets.road import RoadProfile, bundled_road, read_road_csv, table1_road

__all__ = ["RoadProfile", "bundled_road", "read_road_csv", "table1_road"]
