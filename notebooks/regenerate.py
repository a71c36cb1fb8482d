"""Execute the notebooks at full size and save them with their outputs (figures included).

    python notebooks/regenerate.py [NAME.ipynb ...]     # default: every notebook here

Each runs with ``JAXTRACK_NOTEBOOK_FULL=1`` (the size the notebooks describe; the tests
run them reduced) in a fresh kernel, figures inline at ``DPI`` so that the files stay
small. A notebook that raises is not written back.
"""

import os
import pathlib
import sys
import time

import nbformat
from nbclient import NotebookClient

HERE = pathlib.Path(__file__).parent
DPI = 60  # inline figures: ~30-80 kB each at the notebooks' figure sizes
_SETUP = ("import matplotlib\n"
          f"matplotlib.rcParams['figure.dpi'] = {DPI}\n"
          "%config InlineBackend.figure_formats = ['png']")


def regenerate(path: pathlib.Path, timeout: int = 3600) -> float:
    nb = nbformat.read(path, as_version=4)
    nb.cells.insert(0, nbformat.v4.new_code_cell(_SETUP))
    t0 = time.perf_counter()
    os.environ["JAXTRACK_NOTEBOOK_FULL"] = "1"  # the kernel inherits it
    NotebookClient(nb, timeout=timeout, kernel_name="python3",
                   resources={"metadata": {"path": str(path.parent)}}).execute()
    nb.cells.pop(0)
    for i, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            cell.execution_count = i  # stable numbering (the setup cell is gone)
            for out in cell.get("outputs", []):
                if "execution_count" in out:
                    out["execution_count"] = i
    nbformat.write(nb, path)
    return time.perf_counter() - t0


def main(names):
    paths = [HERE / n for n in names] if names else sorted(HERE.glob("*.ipynb"))
    for p in paths:
        print(f"{p.name}: executing at full size ...", flush=True)
        print(f"{p.name}: written with its outputs in {regenerate(p):.0f} s", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
