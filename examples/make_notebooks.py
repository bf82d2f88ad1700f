"""Write the example notebooks (outputs empty: the test suite runs them top to bottom)."""

from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).resolve().parent

DESIGN = [
    new_markdown_cell("""# Design a small duct and judge it off-nominal

The toolkit as a library (docs/python-api.md): load a problem, change it in code, solve it,
replay the solution on rigs that are not the model, and save what a rig would run."""),
    new_code_cell("""import mcr_opt

problem = mcr_opt.load_problem("small_duct.toml")
print(problem.robot)
print("lumen radius [mm]:", problem.lumen.radius_m * 1e3)"""),
    new_markdown_cell("""Sections are frozen dataclasses: `replace` makes a checked copy. Values take the
file's lab units (`moduli_kPa`) or SI, and a value out of range is refused by key, as in a file."""),
    new_code_cell("""softer = problem.replace(robot=problem.robot.replace(moduli_kPa=(400, 400, 8000)))
try:
    problem.robot.replace(moduli_kPa=(400, 400, 0))
except mcr_opt.InputError as error:
    print("refused:", error)
try:
    problem.replace(robot=problem.robot.replace(diameter_mm=8))  # wider than the 7 mm duct
except mcr_opt.InputError as error:
    print("refused:", error)"""),
    new_code_cell("""solution = mcr_opt.solve(softer, starts=2, workers=1)
m = solution.metrics
print(f"mean error {m['mean_spatial_error_mm']:.2f} mm, smallest clearance {m['min_clearance_mm']:.2f} mm, "
      f"stable throughout: {m['stable_throughout']}, {m['starts']} starts in {m['solve_time_s']:.1f} s")"""),
    new_markdown_cell("""## Off-nominal

The same schedule replayed on rigs that differ from the model (the `simulate` command's
flags as keywords): a softer robot, a coil gain error, a tilted coil frame, a stray field."""),
    new_code_cell("""conditions = {
    "nominal": {},
    "moduli -10 %": {"stiffness_scale": 0.9},
    "coil gain +5 %": {"field_scale": 1.05},
    "coil tilted 2 deg about y": {"misalignment_deg": (0.0, 2.0)},
    "stray field 0.5 mT along x": {"field_offset_mT": (0.5, 0.0, 0.0)},
}
errors = {}
for label, options in conditions.items():
    sim = mcr_opt.simulate(solution, **options)
    errors[label] = sim.metrics["mean_spatial_error_mm"]
    print(f"{label:28s} mean error {errors[label]:5.2f} mm, clearance {sim.metrics['min_clearance_mm']:5.2f} mm, "
          f"contact free: {sim.metrics['contact_free']}")
assert abs(errors["nominal"] - solution.metrics["mean_spatial_error_mm"]) < 1e-6  # the solve's own replay"""),
    new_code_cell("""from pathlib import Path

Path("out").mkdir(exist_ok=True)
solution.save("out/solution.json")
again = mcr_opt.load_solution("out/solution.json")
assert again.metrics == solution.metrics
print("saved; view it with: mcr-opt view out/solution.json -o out/view.html")"""),
]


def main():
    nb = new_notebook(cells=DESIGN, metadata={"kernelspec": {"name": "python3", "display_name": "Python 3",
                                                             "language": "python"}})
    nbformat.write(nb, HERE / "design_and_judge.ipynb")


if __name__ == "__main__":
    main()
