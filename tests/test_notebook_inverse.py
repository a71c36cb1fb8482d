"""notebooks/inverse.ipynb runs top to bottom at its reduced size (tests/_notebook.py)."""

import pytest
from _notebook import execute


@pytest.mark.slow
def test_inverse_notebook_executes():
    assert not execute("inverse")
