"""Shared test helpers."""

import numpy as np


def assert_close(actual, expected, rtol: float = 1e-7, atol: float = 0.0, what: str = "") -> None:
    """np.testing.assert_allclose with a label that names what was compared."""
    np.testing.assert_allclose(
        np.asarray(actual), np.asarray(expected), rtol=rtol, atol=atol, err_msg=what
    )
