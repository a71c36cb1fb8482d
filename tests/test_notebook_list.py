"""Every notebook has its test file."""

import pathlib


def test_every_notebook_is_executed_by_a_test():
    here = pathlib.Path(__file__).parent
    notebooks = {p.stem for p in (here.parents[0] / "notebooks").glob("*.ipynb")}
    tested = {p.stem.removeprefix("test_notebook_") for p in here.glob("test_notebook_*.py")}
    assert notebooks <= tested, sorted(notebooks - tested)
