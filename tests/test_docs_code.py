"""Every Python code block of the README and the docs runs as written, so the tour cannot rot
(issue 42): the blocks of one page run in order, in one namespace, in a fresh folder (the files
they write land there).

The blocks of docs/distributed.md need a Dask cluster (the `[distributed]` extra, which
.ci/run installs); its SLURM block is run, with stand-ins for ``sbatch``/``scancel``, by
``tests/test_distributed.py::test_the_slurm_example_runs_through_dask_jobqueue``."""

import pathlib
import re
import time

import pytest

ROOT = pathlib.Path(__file__).parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
#: blocks run by a dedicated test instead (page, the block's first code line)
ELSEWHERE = {("distributed.md", "# dask-jobqueue comes with the [distributed] extra"):
             "tests/test_distributed.py::test_the_slurm_example_runs_through_dask_jobqueue"}


def python_blocks(path):
    """The ```python blocks of a Markdown page, in order."""
    return re.findall(r"^```python\n(.*?)^```", path.read_text(encoding="utf-8"), flags=re.S | re.M)


def _run_page(path, tmp_path, monkeypatch):
    import jax

    jax.config.update("jax_enable_x64", True)
    monkeypatch.chdir(tmp_path)
    ns = {"__name__": "__docs__"}
    ran = 0
    for i, code in enumerate(python_blocks(path)):
        if (path.name, code.strip().splitlines()[0]) in ELSEWHERE:
            continue
        t = time.perf_counter()
        try:
            exec(compile(code, f"{path.name} block {i + 1}", "exec"), ns)
        except Exception as err:  # noqa: BLE001 - name the block that failed
            raise AssertionError(f"{path.name}, Python block {i + 1} fails as written: "
                                 f"{type(err).__name__}: {err}") from err
        print(f"{path.name} block {i + 1}: {time.perf_counter() - t:.1f} s")
        ran += 1
    return ran


def test_every_page_with_code_is_run_by_a_test():
    """A page with a Python block is one of the pages the tests below run (a new page with code
    fails here until it has its test), and every block left to another test exists."""
    with_code = {p.name for p in PAGES if python_blocks(p)}
    assert with_code == {"README.md", "distributed.md"}, with_code
    for (page, first), test in ELSEWHERE.items():
        assert any(b.strip().startswith(first) for b in python_blocks(ROOT / "docs" / page)), (page, first)
        name = test.split("::")[1]
        assert f"def {name}(" in (ROOT / test.split("::")[0]).read_text()


@pytest.mark.slow  # ~2 min: the whole README tour (torus 64², the disk, dynamics, design, a sweep, 1000 cells)
def test_the_readme_tour_runs_as_written(tmp_path, monkeypatch):
    assert _run_page(ROOT / "README.md", tmp_path, monkeypatch) == len(python_blocks(ROOT / "README.md"))


@pytest.mark.slow  # ~1 min: a 2-worker LocalCluster
def test_the_distributed_page_runs_as_written(tmp_path, monkeypatch):
    pytest.importorskip("distributed")
    assert _run_page(ROOT / "docs" / "distributed.md", tmp_path, monkeypatch) >= 1
