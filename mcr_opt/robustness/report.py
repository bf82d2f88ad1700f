"""The robustness report as text: the full table (``robustness.txt``) and the short form
that ``solve`` prints after every design (:func:`short_report`)."""

from __future__ import annotations

from ..rig_conditions import RobustSpec, RowOrder, default_robust_spec
from .evaluate import DEFAULT_IMPERFECTION_DEG, Robustness, evaluate


def _yes(b: bool) -> str:
    return "yes" if b else "NO"


def describe_classes(spec: RobustSpec) -> str:
    """``stray_field_mT = 0.5 mT, ..., advance_first = true``: the classes and their sizes."""
    return ", ".join(f"{c.key} = true" if isinstance(c, RowOrder) else c.describe() for c in spec.classes) or "none"


def spec_line(spec: RobustSpec) -> str:
    return "error classes: " + describe_classes(spec)


def distribution_line(rb: Robustness) -> str:
    mc = rb.monte_carlo
    if mc is None:
        return "Monte-Carlo: no draws"
    line = (f"Monte-Carlo, {len(rb.draws)} draws (seed {rb.seed}, every class at once, uniform within its size, "
            f"imperfection {rb.imperfection_deg:g} deg): mean error median {mc['median_mm']:.2f} mm, "
            f"95th percentile {mc['p95_mm']:.2f} mm, worst {mc['worst_mm']:.2f} mm (draw {mc['worst_draw']}), "
            f"stable in {100 * mc['fraction_stable']:.0f} %")
    if "min_clearance_worst_mm" in mc:
        line += (f"; lumen clearance median {mc['min_clearance_median_mm']:.2f} mm, 5th percentile "
                 f"{mc['min_clearance_p5_mm']:.2f} mm, worst {mc['min_clearance_worst_mm']:.2f} mm, contact free in "
                 f"{100 * mc['fraction_contact_free']:.0f} %, largest wall force {mc['max_contact_force_worst_mN']:.2f} mN")
    return line


def table(rb: Robustness, title: str = "") -> str:
    """The per-scenario table a user reads, then the worst scenario and the distribution."""
    w = max([len("scenario")] + [len(r.condition.label) + (2 if not d else 0)
                                 for r, d in zip(rb.scenarios, rb.declared)])
    lines = []
    if title:
        lines.append(title)
    lines.append(spec_line(rb.spec) + (f" (from {rb.spec_source})" if rb.spec_source else ""))
    lumen = rb.nominal.min_clearance_mm is not None
    head = f"  {'clearance':>9}  {'wall force':>10}" if lumen else ""
    units = f"  {'[mm]':>9}  {'[mN]':>10}" if lumen else ""
    lines.append(f"{'scenario':<{w}}  {'mean error':>10}  {'worst step':>15}  {'stable':>6}  {'max twist':>9}{head}")
    lines.append(f"{'':<{w}}  {'[mm]':>10}  {'[mm]':>15}  {'':>6}  {'[deg]':>9}{units}")
    for r, d in zip(rb.scenarios, rb.declared):
        t, e = r.worst_step
        label = r.condition.label + ("" if d else " *")
        conv = "" if r.converged else "  (not all equilibria converged)"
        clear = f"  {r.min_clearance_mm:>9.2f}  {r.max_contact_force_mN:>10.2f}" if lumen else ""
        lines.append(f"{label:<{w}}  {r.mean_error_mm:>10.2f}  {f'{e:.2f} (step {t})':>15}  {_yes(r.stable):>6}  "
                     f"{r.max_twist_deg:>9.2f}{clear}{conv}")
    if not all(rb.declared):
        lines.append("* not a declared scenario: the nominal rig with the robot's random imperfections alone")
    worst = rb.worst_scenario
    lines.append(f"worst scenario: {worst.condition.label}, {worst.mean_error_mm:.2f} mm "
                 f"(nominal {rb.nominal.mean_error_mm:.2f} mm); stable in all scenarios: "
                 f"{_yes(all(r.stable for r in rb.scenarios))}")
    if lumen:
        tight = min(rb.scenarios, key=lambda r: r.min_clearance_mm)
        lines.append(f"smallest clearance: {tight.min_clearance_mm:.2f} mm ({tight.condition.label}); contact free in "
                     f"all scenarios: {_yes(all(r.min_clearance_mm >= 0 for r in rb.scenarios))}")
    lines.append(distribution_line(rb))
    return "\n".join(lines) + "\n"


def short_summary(rb: Robustness) -> tuple[dict, str]:
    """A few numbers and lines: worst scenario and its error, stable in all, MC median/p95."""
    worst = rb.worst_scenario
    mc = rb.monte_carlo
    d = {"nominal_mm": rb.nominal.mean_error_mm,
         "worst_scenario": worst.condition.label, "worst_scenario_mm": worst.mean_error_mm,
         "stable_in_all_scenarios": all(r.stable for r in rb.scenarios),
         "unstable_scenarios": [r.condition.label for r in rb.scenarios if not r.stable],
         "max_twist_deg": max(r.max_twist_deg for r in rb.scenarios),
         "scenarios": len(rb.scenarios),
         "spec": rb.spec.to_json(),
         "monte_carlo": None if mc is None else {"draws": len(rb.draws), "seed": rb.seed,
                                                 "imperfection_deg": rb.imperfection_deg,
                                                 **{k: mc[k] for k in ("median_mm", "p95_mm", "worst_mm",
                                                                        "fraction_stable")}}}
    lines = [f"robustness ({len(rb.scenarios)} scenarios; {spec_line(rb.spec)}):",
             f"  worst scenario: {worst.condition.label}, {worst.mean_error_mm:.2f} mm "
             f"(nominal {rb.nominal.mean_error_mm:.2f} mm); stable in all: {_yes(d['stable_in_all_scenarios'])}"
             + (f" (unstable: {', '.join(d['unstable_scenarios'])})" if d["unstable_scenarios"] else "")]
    if mc is not None:
        lines.append(f"  Monte-Carlo ({len(rb.draws)} draws, seed {rb.seed}): median {mc['median_mm']:.2f} mm, "
                     f"95th percentile {mc['p95_mm']:.2f} mm, worst {mc['worst_mm']:.2f} mm, "
                     f"stable in {100 * mc['fraction_stable']:.0f} %")
    return d, "\n".join(lines)


def short_report(chain_design, schedule, path_points_world, spec: RobustSpec | None = None, *, draws: int = 0,
                 seed: int | None = None, imperfection_deg: float = DEFAULT_IMPERFECTION_DEG,
                 segments_per_link: int = 10, workers: int | None = None,
                 progress: bool = False) -> tuple[dict, str]:
    """The short robustness form of a design, for ``solve`` to print after every design.

    Replays ``chain_design`` (a :class:`~mcr_opt.replay.chain.ChainDesign`) with
    ``schedule`` (rows of (insertion_m, field_T world)) under every scenario of ``spec``
    (default :data:`~mcr_opt.rig_conditions.DEFAULT_ROBUST`), plus ``draws`` Monte-Carlo draws
    (0: scenarios only, about 16 replays), in a process pool over ``workers`` processes.
    Returns ``(summary dict, text of 2-3 lines)``; the dict is JSON-able (finite numbers
    when the path is given) and can go into ``solution.json``.
    """
    spec = spec or default_robust_spec()
    rb = evaluate(chain_design, schedule, path_points_world, spec, draws=int(draws), seed=seed,
                  imperfection_deg=imperfection_deg, segments_per_link=segments_per_link, workers=workers,
                  progress=progress)
    return short_summary(rb)
