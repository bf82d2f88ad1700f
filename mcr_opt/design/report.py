"""Per-step diagnostics, the printed table, and the free-space ramp comparison (Sec. II-D)."""

from __future__ import annotations

import numpy as np

from .. import model
from ..problem import Problem
from ..replay.chain import replay, whole_link_frames
from .chain import chain_design
from .residual import step_diagnostics


def design_steps(problem: Problem, directions, schedule) -> list[dict]:
    """solution.json ``steps`` (docs/file-formats.md): Eq. 2 at the desired angles with the field the rig holds there."""
    l = problem.robot.link_length_m
    fields = {int(round(s / l)): B for s, B in schedule if abs(s / l - round(s / l)) < 1e-9}
    return step_diagnostics(problem, directions, [fields[t] for t in problem.design_step_list])


def design_object(problem: Problem, best, results, robustness: dict) -> dict:
    """solution.json ``design`` (docs/file-formats.md): which solver and field parametrization made the schedule,
    what it was designed against (``robust``, null for a nominal design) and how the
    chosen design fared under the checked scenarios (``robustness``, from every solve)."""
    from .formulations import FORMULATIONS
    from .multistart import design_conditions

    form = FORMULATIONS[problem.formulation]
    field = "fixed" if problem.fixed_field_T is not None else problem.field_parametrization
    robust = None
    if problem.robust is not None:
        errors = [r.mean_spatial_error_mm for r in best.condition_replays]
        robust = {**problem.robust.to_json(),
                  "scenarios": [c.to_json() for c in design_conditions(problem)],
                  "scenario_mean_error_mm": errors, "worst_mm": float(max(errors)),
                  "objective_mm": best.objective_value,
                  "stable_in_all": best.stable_in_all}
    return {"solver": form.solver, "formulation": form.name, "field_parametrization": field,
            "robust": robust, "robustness": robustness}


def table(problem: Problem, steps: list[dict], best, results, solve_time_s: float) -> str:
    """The per-step table and totals that ``solve`` prints."""
    rep = best.replay
    frames = whole_link_frames(rep.frames, problem.robot.link_length_m, problem.robot.n_links)
    errs = dict(zip(sorted(frames), rep.step_mean_error_mm))
    lines = [f"{problem.name}: formulation {problem.formulation} (fields: {problem.field_parametrization}), "
             f"start {best.index} of {len(results)}",
             f"{'step':>4} {'|lambda| max':>13} {'eig(desired)':>12} {'eig(replay)':>11} "
             f"{'Bx':>7} {'By':>7} {'Bz':>7} {'error':>8}",
             f"{'':>4} {'[uN m]':>13} {'':>12} {'':>11} {'[mT]':>7} {'[mT]':>7} {'[mT]':>7} {'[mm]':>8}"]
    for s in steps:
        t = s["inserted_links"]
        B = 1e3 * np.asarray(s["field_T"])
        eig_replay = frames[t].min_hessian_eig if t in frames else float("nan")
        lines.append(f"{t:>4} {1e6 * float(np.max(s['residual_Nm'])):>13.3f} {s['min_hessian_eig']:>12.3f} "
                     f"{eig_replay:>11.3f} {B[0]:>7.2f} {B[1]:>7.2f} {B[2]:>7.2f} {errs.get(t, float('nan')):>8.2f}")
    worst = int(np.argmax(rep.step_mean_error_mm)) + 1 if rep.step_mean_error_mm else 0
    lines += [
        f"mean error {rep.mean_spatial_error_mm:.2f} mm (replay, {rep.segments_per_link} segments/link); "
        f"worst step {worst} ({max(rep.step_mean_error_mm, default=float('nan')):.2f} mm)",
        f"stable throughout: {'yes' if rep.stable_throughout else 'NO'} "
        f"(smallest eigenvalue {min(f.min_hessian_eig for f in rep.frames):.3f}); "
        f"max twist {rep.max_twist_deg:.2f} deg",
        f"solve time {solve_time_s:.1f} s; starts converged {sum(r.converged for r in results)}/{len(results)} "
        f"({sum(r.dropped for r in results)} dropped behind the best, {sum(r.capped for r in results)} "
        f"stopped at the iteration guard)",
        f"designed {designed_against(problem)}",
    ]
    return "\n".join(lines)


def designed_against(problem: Problem) -> str:
    """What the design was made for, in words: nominal, the declared [robust] table, or the default one."""
    if problem.robust is None:
        return "nominal (--no-robust): not against the rig's errors"
    which = "the problem's [robust] table" if problem.robust.declared else \
        "the default rig-error table (no [robust] in the problem; --no-robust for a nominal design)"
    return f"against {which}: {len(problem.robust.scenarios()) - 1} scenarios"


def tip_angles(frame) -> tuple[float, float]:
    """(bend, twist) of the tip in degrees: the angle between tip axis and base axis, and
    the twist accumulated along the body (sum of qz)."""
    q = frame.joint_angles_rad
    if not len(q):
        return 0.0, 0.0
    tip = model.chain_rotations(q)[-1][:, 2]
    return float(np.degrees(np.arccos(np.clip(tip[2], -1, 1)))), float(np.degrees(np.sum(q[:, 2])))


def ramp_comparison(problem: Problem, directions) -> dict:
    """Replay the design, fully inserted, under a 0 -> fixed field ramp, with the problem's
    material and the comparison material, from a slightly perturbed straight shape."""
    rep = problem.report
    robot = problem.robot
    length = robot.length_m
    rows = [(length, problem.fixed_field_T * (j / rep.ramp_rows)) for j in range(1, rep.ramp_rows + 1)]
    out = {"field_mT": [1e3 * float(np.linalg.norm(B)) for _, B in rows], "materials": []}
    materials = [("problem", robot)] + [(f"compare {i + 1}", robot.with_moduli(E, core)) for i, (E, core)
                                        in enumerate(zip(rep.compare_moduli_Pa, rep.compare_core_diameter_m))]
    for label, rob in materials:
        design = chain_design(problem, directions, rob)
        res = replay(design, rows, 10, start_inserted_m=length, perturbation_rad=rep.perturbation_rad)
        bends, twists = zip(*(tip_angles(f) for f in res.frames))
        out["materials"].append({"label": label, "moduli_Pa": list(rob.moduli_Pa),
                                 "core_diameter_m": rob.core_diameter_m,
                                 "tip_bend_deg": list(bends), "tip_twist_deg": list(twists),
                                 "max_twist_deg": res.max_twist_deg,
                                 "stable": [f.stable for f in res.frames],
                                 "final_points_m": res.frames[-1].points_m})
    return out


def ramp_table(ramp: dict) -> str:
    """Tip bend and twist along the ramp, one column pair per material."""
    mats = ramp["materials"]
    names = [chr(ord("A") + i) for i in range(len(mats))]
    head = f"{'B [mT]':>7} |" + "|".join(f" {'bend ' + n:>7} {'twist ' + n:>8} " for n in names)
    lines = ["free-space ramp (fully inserted, field ramped from 0; twist = sum of qz along the body):", head]
    n = len(ramp["field_mT"])
    for j in sorted({0, n // 4, n // 2, 3 * n // 4, n - 1}):
        lines.append(f"{ramp['field_mT'][j]:>7.1f} |" + "|".join(
            f" {m['tip_bend_deg'][j]:>7.1f} {m['tip_twist_deg'][j]:>8.1f} " for m in mats))
    for name, m in zip(names, mats):
        E = np.asarray(m["moduli_Pa"]) / 1e3
        lines.append(f"{name}: Ex/Ey/Ez = {E[0]:.0f}/{E[1]:.0f}/{E[2]:.0f} kPa, core {1e3 * m['core_diameter_m']:.1f} mm"
                     f" ({m['label']}); at full field bend {m['tip_bend_deg'][-1]:.1f} deg, "
                     f"max twist {m['max_twist_deg']:.1f} deg, stable throughout {all(m['stable'])}")
    return "\n".join(lines)
