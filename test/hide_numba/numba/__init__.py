"""A stand-in that makes ``import numba`` fail as where it is not installed: this folder first on
PYTHONPATH (or sys.path) runs the package, and every process it starts, on its numpy path where
numba is installed (test/conftest.py puts it there unless KUKF_TEST_NUMBA=1)."""

raise ModuleNotFoundError("No module named 'numba' (hidden by test/hide_numba)", name="numba")
