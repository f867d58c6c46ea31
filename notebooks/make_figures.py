"""Run each notebook's code cells (as tests/test_notebooks.py does) and ship the figures it writes
for the documentation: copies in notebooks/figures/ and a closing "Figures" cell that shows them.

Run from the repository root: ``python notebooks/make_figures.py [NAME.ipynb ...]``.
"""

import json
import os
import pathlib
import shutil
import sys
import tempfile
import time

root = pathlib.Path(__file__).resolve().parent.parent
names = sys.argv[1:]
figs = root / "notebooks" / "figures"
figs.mkdir(exist_ok=True)
for path in sorted((root / "notebooks").glob("*.ipynb")):
    if names and path.name not in names:
        continue
    t0 = time.time()
    nb = json.loads(path.read_text())
    tmp = tempfile.mkdtemp()
    cwd = os.getcwd(); os.chdir(tmp)
    ns = {}
    try:
        for cell in nb["cells"]:
            if cell["cell_type"] == "code":
                src = cell["source"] if isinstance(cell["source"], str) else "".join(cell["source"])
                exec(compile(src, path.name, "exec"), ns)
    finally:
        os.chdir(cwd)
    pngs = sorted(p for p in os.listdir(tmp) if p.endswith(".png"))
    links = []
    for p in pngs:
        dst = f"{path.stem}__{p}"
        shutil.copy(os.path.join(tmp, p), figs / dst)
        links.append(f"![{p[:-4].replace('_', ' ')}](figures/{dst})")
    nb["cells"] = [c for c in nb["cells"] if not (c["cell_type"] == "markdown" and "".join(c["source"]).startswith("## Figures"))]
    nb["cells"].append({"cell_type": "markdown", "id": "figures", "metadata": {}, "source":
        "## Figures\n\nThe figures this notebook writes, as produced by running it (they are regenerated "
        "into the working directory on every run; these copies are shipped for the documentation).\n\n"
        + "\n\n".join(links) + "\n"})
    path.write_text(json.dumps(nb, indent=1, ensure_ascii=True) + "\n")
    print(path.name, pngs, f"{time.time() - t0:.0f}s", flush=True)
