"""The array type the numpy-based baselines (smpc, linear_mpc, nmpc) annotate with."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

#: A float64 numpy array (vectors, matrices, solution vectors).
FloatArray = npt.NDArray[np.float64]
