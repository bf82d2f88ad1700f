"""The robot as built (docs/as_built.md): what a run measured (``observations``), the
robot as a function of a few parameters (``robot_model``), its identification from the
measurements (``identify``), the ASBUILT.toml record (``document``), and the magnetizing
tray that builds a design (``tray``)."""
