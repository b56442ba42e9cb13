"""The control package's lazy exports resolve, and an unknown name lists the available ones."""

from __future__ import annotations

import progvlm.edge.control as control
import pytest


def test_lazy_exports() -> None:
    assert control.Executor.__name__ == "Executor"
    with pytest.raises(AttributeError, match="Available"):
        _ = control.Nope
