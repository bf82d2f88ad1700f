"""Problem-file text for tests: the paper's braided robot with a given chain and path."""


def braided_problem(name: str, joint_angles_deg, *, link_length_mm=10, increment_mm=1.0,
                    tail: str = "") -> str:
    """A complete problem file (docs/file-formats.md) as text; ``tail`` appends more tables."""
    rows = ", ".join(f"[{qx}, {qy}, {qz}]" for qx, qy, qz in joint_angles_deg)
    return f'''name = "{name}"
[robot]
n_links = {len(joint_angles_deg)}
link_length_mm = {link_length_mm}
diameter_mm = 2.0
core_diameter_mm = 1.0
magnetization_kA_per_m = 100
moduli_kPa = [500, 500, 10000]
[path]
joint_angles_deg = [{rows}]
[insertion]
increment_mm = {increment_mm}
{tail}'''
