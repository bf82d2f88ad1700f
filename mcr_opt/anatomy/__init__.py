"""From anatomy to path and phantom (docs/anatomy.md).

* :mod:`.mesh` reads a duct's closed surface (STL, OBJ) and measures distances to it;
* :mod:`.voxels` finds the inside of a closed surface on a grid (ray parity);
* :mod:`.centerline` extracts the centerline and radius between two points
  (``mcr-opt centerline``, :mod:`.centerline_command`);
* :mod:`.frame` puts a centerline into the robot's base frame at the insertion point;
* :mod:`.tube` sweeps closed tubes; :mod:`.phantom` builds the printable mold of a
  problem's lumen (``mcr-opt phantom``, :mod:`.phantom_command`);
* :mod:`.synthetic` makes surfaces with a known answer (tests, benchmarks).
"""
