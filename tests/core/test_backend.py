"""The one rule for a backend= name (rwref.core.backend)."""

import numba
import pytest

from rwref.core.backend import BACKEND_NAMES, backend_name


def test_names_resolve_to_numba_or_numpy():
    assert backend_name("numba") == "numba" and backend_name("numpy") == "numpy"
    assert backend_name("auto") == ("numpy" if numba.config.DISABLE_JIT else "numba")
    assert BACKEND_NAMES == ("auto", "numba", "numpy")


def test_auto_takes_the_numpy_twins_without_the_jit(monkeypatch):
    monkeypatch.setattr(numba.config, "DISABLE_JIT", 1)
    assert backend_name("auto") == "numpy"
    monkeypatch.setattr(numba.config, "DISABLE_JIT", 0)
    assert backend_name("auto") == "numba"


@pytest.mark.parametrize("bad", ["cuda", "NUMBA", "", None, 1])
def test_other_values_are_refused(bad):
    with pytest.raises(ValueError, match="backend: expected 'auto', 'numba' or 'numpy'"):
        backend_name(bad)
