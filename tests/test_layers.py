"""The layering the README states, enforced: import-linter's contracts (``pyproject.toml``,
``[tool.importlinter]``) hold on the tree, and break when an upward import is added; ``bench --help``
loads neither torch nor pandas."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("common", "plants", "scenarios", "controllers", "bench", "reports")
LINT = Path(sys.executable).parent / "lint-imports"


def _lint(where: Path) -> subprocess.CompletedProcess[str]:
    # The packages are found on PYTHONPATH first, so a copy in ``where`` is what gets analysed.
    env = {**os.environ, "PYTHONPATH": str(where), "NO_COLOR": "1"}
    return subprocess.run([str(LINT)], cwd=where, env=env, capture_output=True, text=True, timeout=120)


def _copy(tmp_path: Path) -> Path:
    for name in PACKAGES:
        shutil.copytree(ROOT / name, tmp_path / name, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    return tmp_path


def test_the_layering_contracts_hold_on_the_tree():
    done = _lint(ROOT)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "3 kept, 0 broken" in done.stdout


@pytest.mark.parametrize(
    ("module", "line", "contract"),
    [
        ("plants/__init__.py", "import scenarios.episodes", "layers: common <- plants"),
        ("common/atomic.py", "from bench import metrics", "layers: common <- plants"),
        ("reports/table.py", "import bench.core.metrics", "reports imports nothing of bench"),
        ("bench/core/metrics.py", "import bench.workflows.robust", "bench by job"),
    ],
)
def test_an_upward_import_breaks_a_contract(tmp_path, module, line, contract):
    tree = _copy(tmp_path)
    target = tree / module
    target.write_text(
        target.read_text(encoding="utf-8") + f"\n{line}  # an upward import\n", encoding="utf-8"
    )
    done = _lint(tree)
    assert done.returncode == 1, done.stdout + done.stderr
    broken = [row for row in done.stdout.splitlines() if row.endswith("BROKEN")]
    # (common importing bench also breaks the reports contract, through reports' use of common.)
    assert any(row.startswith(contract) for row in broken), done.stdout


def test_bench_help_loads_neither_torch_nor_pandas():
    probe = (
        "import sys\n"
        "from bench.cli import main\n"
        "try:\n"
        "    main(['--help'])\n"
        "except SystemExit:\n"
        "    pass\n"
        "print(sorted({'torch', 'pandas'} & set(sys.modules)))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, timeout=120, check=True
    )
    assert "usage: bench" in done.stdout
    assert done.stdout.strip().splitlines()[-1] == "[]"


def _cycles(graph) -> list[tuple[str, ...]]:
    """Every import ``a -> b`` that closes a circle, with the way back: ``(a, b, ..., a)``."""
    found = []
    for importer in sorted(graph.modules):
        for imported in sorted(graph.find_modules_directly_imported_by(importer)):
            back = graph.find_shortest_chain(importer=imported, imported=importer)
            if back is not None:
                found.append((importer, *back))
    return found


def test_no_module_imports_itself_through_others():
    """No import circle at run time (imports under ``TYPE_CHECKING`` are annotations only), and a
    circle is found where one is made."""
    import grimp

    graph = grimp.build_graph(*PACKAGES, exclude_type_checking_imports=True)
    assert _cycles(graph) == []
    graph.add_import(importer="plants.base", imported="bench.tune.loop")
    assert ("plants.base", "bench.tune.loop") in {c[:2] for c in _cycles(graph)}
