"""The array types of the service's signatures (numpy.typing), named once.

numpy's stubs cannot follow dtypes through every operator, so a function that builds an array
from others often reads as returning ``Any``; such results are bound to a variable annotated
with one of these types before they are returned.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

#: real arrays: states, commands, matrices, distances
FloatArray = NDArray[np.float64]
#: eigenvalues
ComplexArray = NDArray[np.complex128]
#: index arrays (positions into another array)
IndexArray = NDArray[np.integer[Any]]
#: masks
BoolArray = NDArray[np.bool_]
#: arrays of any dtype (stored columns, model parameters as loaded)
AnyArray = NDArray[Any]

__all__ = ["AnyArray", "BoolArray", "ComplexArray", "FloatArray", "IndexArray"]
