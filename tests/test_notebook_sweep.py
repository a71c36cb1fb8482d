"""notebooks/sweep.ipynb runs top to bottom at its reduced size (tests/_notebook.py)."""

import pytest
from _notebook import execute


@pytest.mark.slow
def test_sweep_notebook_executes():
    assert not execute("sweep")
