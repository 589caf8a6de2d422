"""simpleeval's own evaluation of mission expressions: the reference the evaluator must match.

The mission's evaluator validates a formula with simpleeval and then runs closures built
from it; these helpers evaluate the same text with a plain simpleeval evaluator and the
language's tables (:data:`~gcs_bearing.mission.expressions.OPERATORS`, ``FUNCTIONS``,
``CONSTANTS``), broadcasting as :class:`~gcs_bearing.mission.Expression` does.
"""

from __future__ import annotations

import numpy as np
from simpleeval import SimpleEval

from gcs_bearing.mission.expressions import CONSTANTS, FUNCTIONS, OPERATORS


def simpleeval_value(expr, t, **agent) -> np.ndarray:
    """``expr`` at time ``t`` (and ``i, px, py, pz``), walked by simpleeval."""
    evaluator = SimpleEval(
        operators=dict(OPERATORS), functions=dict(FUNCTIONS), names={**CONSTANTS, "t": t, **agent}
    )
    with np.errstate(all="ignore"):
        value = evaluator.eval(expr.text.strip())
    shape = np.broadcast_shapes(np.shape(t), *(np.shape(v) for v in agent.values()))
    return np.broadcast_to(np.asarray(value, dtype=float), shape)


def simpleeval_vector(vec, t, ids, p) -> np.ndarray:
    """A vector expression for agents ``ids (n,)`` at ``p (..., n, d)``, walked by simpleeval."""
    p = np.asarray(p, dtype=float)
    d = p.shape[-1]
    coords = {
        name: (p[..., k] if k < d else np.zeros(p.shape[:-1]))
        for k, name in enumerate(("px", "py", "pz"))
    }
    ids = np.asarray(ids, dtype=float)
    return np.stack([simpleeval_value(c, t, i=ids, **coords) for c in vec.components], axis=-1)
