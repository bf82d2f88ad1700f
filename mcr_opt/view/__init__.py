"""The 3-D viewer of a solution's insertion (docs/viewer.md): one self-contained HTML file."""
