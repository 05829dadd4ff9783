"""Central differences, the independent check of the policies' analytic scores and Fisher
information (imported by the test modules of this folder)."""

import numpy as np


def central_diff(f, params, h):
    """d f / d params by central differences, stacked on the last axis."""
    cols = []
    for a in range(params.size):
        e = np.zeros_like(params)
        e[a] = h
        cols.append((f(params + e) - f(params - e)) / (2 * h))
    return np.stack(cols, axis=-1)
