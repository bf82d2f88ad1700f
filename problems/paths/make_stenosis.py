"""Write bile_duct_stenosis.csv: the bile duct centerline with a radius_mm column.

The radius follows the bile duct's lumen (problems/bile_duct.toml: the 2.6 mm papilla at
the insertion point widening to 7 mm by the first link end) with a stenosis narrowing it
to 3 mm diameter at 30 mm of arc length, a cosine taper over 10 mm either side. The
radius of each centerline point is taken at its nearest point on the path's polyline
(its arc length there). Run from the repository: python problems/paths/make_stenosis.py
"""

from pathlib import Path

import numpy as np

from mcr_opt import model
from mcr_opt.lumen import Tube, smooth_centerline
from mcr_opt.planning.cloud import read_centerline_csv

HERE = Path(__file__).parent
PATH_DEG = [[0, 0, 0], [0, 30, 0], [0, 50, 0], [0, 60, 0], [0, 40, 0]]  # problems/bile_duct.toml


STENOSIS_MM = 30.0  # arc length of the narrowest point


def radius_mm(arc_mm, at_mm=STENOSIS_MM):
    base = np.interp(arc_mm, [0.0, 10.0], [1.3, 3.5])  # papilla, then the 7 mm duct
    taper = np.clip(np.abs(arc_mm - at_mm) / 10.0, 0.0, 1.0)
    narrow = 1.5 + (3.5 - 1.5) * 0.5 * (1 - np.cos(np.pi * taper))
    return np.minimum(base, narrow)


def main(at_mm=STENOSIS_MM, name="bile_duct_stenosis.csv"):
    pts = read_centerline_csv(HERE / "bile_duct.csv")
    link_points = model.chain_points(np.radians(PATH_DEG), 10.0)
    arc = Tube(*smooth_centerline(link_points, 1.0)).project(pts).arc
    out = [f"# bile duct centerline (bile_duct.csv) with a stenosis to 3 mm diameter at {at_mm:g} mm "
           "(make_stenosis.py); base frame, mm", "x_mm,y_mm,z_mm,radius_mm"]
    out += [f"{x:.4f},{y:.4f},{z:.4f},{r:.4f}" for (x, y, z), r in zip(pts, radius_mm(arc, at_mm))]
    (HERE / name).write_text("\n".join(out) + "\n")


if __name__ == "__main__":
    main()
