"""Small problems for the design tests (the paper's braided robot, two links)."""

from mcr_opt.design.formulations import settle
from mcr_opt.problem_reader import load_problem
from problem_text import braided_problem


def small_text(profile, formulation, starts, field="steps"):
    """A two-link problem file as text (5 mm increments: 2 rows per link)."""
    return braided_problem("small", [(0, 0, 0), (0, 40, 0)], increment_mm=5,
                           tail=f'[magnetization]\nprofile = "{profile}"\n[field]\nparametrization = "{field}"\n'
                                f'[solver]\nformulation = "{formulation}"\nstarts = {starts}\n')


def small(tmp_path, profile="free", formulation="insertion", starts=2, field="steps"):
    """That problem, written into tmp_path, read and settled."""
    path = tmp_path / f"{profile}_{formulation}_{field}.toml"
    path.write_text(small_text(profile, formulation, starts, field))
    return settle(load_problem(path))
