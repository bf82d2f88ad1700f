"""The package's layout holds what its docs say: one object per public name whatever is
imported, the library under the command line (never on it), and every file and dotted
name the docs and the README name exists."""

import ast
import importlib
import pkgutil
import re
import subprocess
from pathlib import Path

import pytest

import mcr_opt

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "mcr_opt"


def package_modules() -> list[str]:
    return sorted(m.name for m in pkgutil.walk_packages([str(PACKAGE)], "mcr_opt."))


def is_command(module: str) -> bool:
    """The command-line modules: the dispatcher and each command's argument parser."""
    last = module.rsplit(".", 1)[-1]
    return last in ("cli", "__main__", "command") or last.endswith("_command")


def test_api_names_are_one_object_whatever_is_imported():
    simulate = mcr_opt.simulate
    for name in package_modules():
        if name.endswith(("cosserat", "__main__")) or name.startswith("mcr_opt.view"):
            continue  # optional dependencies; their imports cannot rebind a name of the root
        importlib.import_module(name)
    from mcr_opt import api

    assert mcr_opt.simulate is simulate is api.simulate
    assert callable(mcr_opt.simulate) and not isinstance(mcr_opt.simulate, type(mcr_opt))


def imported_modules(path: Path, module: str) -> set[str]:
    """The absolute names of every module ``path`` imports (relative imports resolved)."""
    tree = ast.parse(path.read_text())
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                parts = parts[:len(parts) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names)
    return out


def test_the_library_never_imports_a_command():
    offenders = []
    for info in pkgutil.walk_packages([str(PACKAGE)], "mcr_opt."):
        if is_command(info.name):
            continue
        spec = importlib.util.find_spec(info.name)
        for imported in imported_modules(Path(spec.origin), info.name):
            if imported.startswith("mcr_opt.") and is_command(imported):
                offenders.append(f"{info.name} imports {imported}")
    assert not offenders, offenders


def tracked_files() -> list[str]:
    out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True)
    if out.returncode != 0:
        pytest.skip("not a git checkout")
    return out.stdout.split()


def doc_texts():
    yield ROOT / "README.md"
    yield from sorted((ROOT / "docs").glob("*.md"))


def test_every_file_the_docs_name_exists():
    files = tracked_files()
    missing = []
    for doc in doc_texts():
        for name in sorted(set(re.findall(r"`([A-Za-z0-9_./-]+\.(?:py|c|ipynb))`", doc.read_text()))):
            if "*" in name or name.startswith(("out/", "OUT", "/")) or name.isupper():
                continue
            if not any(f == name or f.endswith("/" + name) for f in files):
                missing.append(f"{doc.relative_to(ROOT)}: {name}")
    assert not missing, missing


def resolves(dotted: str) -> bool:
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        for attr in parts[cut:]:
            if not hasattr(obj, attr):
                return False
            obj = getattr(obj, attr)
        return True
    return False


def test_every_dotted_name_the_docs_name_exists():
    missing = []
    for doc in doc_texts():
        for name in sorted(set(re.findall(r"\bmcr_opt(?:\.[A-Za-z_][A-Za-z0-9_]*)+", doc.read_text()))):
            if name.endswith("cosserat") or ".cosserat." in name:
                pytest.importorskip("elastica")
            if not resolves(name):
                missing.append(f"{doc.relative_to(ROOT)}: {name}")
    assert not missing, missing
