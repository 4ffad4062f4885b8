"""The type aliases every layer shares (one module, imported from anywhere, importing nothing
of fdo)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["Array", "IntArray"]

#: A float array: states, outputs, rows, matrices.
Array = NDArray[np.float64]
#: An integer array: indices, sample numbers.
IntArray = NDArray[np.int64]
