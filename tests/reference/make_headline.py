"""Write tests/reference/headline.json from fresh default solves of the two ducts.

    python tests/reference/make_headline.py
"""

import json
import subprocess
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

out = {}
with tempfile.TemporaryDirectory() as tmp:
    for name in ("bile_duct", "pancreatic_duct"):
        folder = Path(tmp) / name
        subprocess.run(["mcr-opt", "solve", str(ROOT / "problems" / f"{name}.toml"), "-o", str(folder),
                        "--no-figures", "--no-progress"], check=True, stdout=subprocess.DEVNULL)
        sol = json.loads((folder / "solution.json").read_text())
        out[name] = {"mean_spatial_error_mm": sol["metrics"]["mean_spatial_error_mm"],
                     "worst_mm": sol["design"]["robust"]["worst_mm"],
                     "step_mean_error_mm": sol["metrics"]["step_mean_error_mm"]}
path = ROOT / "tests" / "reference" / "headline.json"
path.write_text(json.dumps(out, indent=1) + "\n")
print(f"wrote {path}")
