"""``mcr-opt view SOLUTION.json [--sim SIM.json] -o VIEW.html`` (docs/viewer.md)."""

from __future__ import annotations

from ..fileio import atomic_write_text, refuse_overwrite


def add_arguments(p):
    p.add_argument("solution", metavar="SOLUTION.json", help="a solution written by mcr-opt solve")
    p.add_argument("--sim", metavar="SIM.json", default=None,
                   help="show this replay's frames (mcr-opt simulate); default: replay the solution now")
    p.add_argument("-o", "--out", metavar="VIEW.html", required=True, help="the page to write")


def run(args) -> int:
    from ..api import simulate
    from ..simulation import load_simulation
    from ..solution import load_solution
    from .scene import page

    refuse_overwrite(args.out, args.solution, *([args.sim] if args.sim else []), option="-o")
    solution = load_solution(args.solution)
    simulation = load_simulation(args.sim) if args.sim else simulate(solution)
    atomic_write_text(args.out, page(solution, simulation))
    print(f"{len(simulation.frames)} rows; wrote {args.out}")
    return 0
