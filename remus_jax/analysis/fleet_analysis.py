"""One fleet's analysis of a cascade: what every hard goal (`tuning.goals`) is measured on.

A tune's training goals (on its margin models, differentiable) and its held-out report (on the held-out fleet, on
the host) both build one `FleetAnalysis` and read each goal's value from it through the goal's own measure, so a
goal is written once and means the same on both fleets.
"""

from __future__ import annotations

from typing import Mapping, NamedTuple

import jax
import numpy as np

from remus_jax.analysis.margins import Margins, worst_margins


class FleetAnalysis(NamedTuple):
    """A cascade on a fleet's linear models.

    Attributes:
        margins: each model's classical margins at the fin input (`remus_jax.analysis.margins.Margins`, (n,) each),
            or None where they were not computed.
        decay: each model's slowest closed-loop decay rate [1/s] (`remus_jax.analysis.closed_loop.decay_rate`; < 0:
            the loop grows), or None where the plant's loops are not judged by it.
        robust: the paper's robust-stability tests over the fleet (`remus_jax.analysis.robust.robust_margins`), or
            None where they do not apply (they are of eq. (8)'s coefficients).
        models: for a set of models (`remus_jax.plants.model_set`), each model's own analysis; None for one model.
    """

    margins: Margins | None = None
    decay: jax.Array | np.ndarray | None = None
    robust: Mapping[str, jax.Array] | None = None
    models: Mapping[str, "FleetAnalysis"] | None = None

    def has(self, part: str) -> bool:
        """Whether the analysis computed `part` ("classical", "robust" or "decay", `tuning.goals.MEASURES`)."""
        return {"classical": self.margins, "robust": self.robust, "decay": self.decay}[part] is not None

    def worst(self) -> dict:
        """The fleet's worst case of each classical margin (`worst_margins`) and, where known, of the decay rate,
        as floats: what a report shows as the fleet's margins."""
        worst = {} if self.margins is None else {name: float(value) for name, value in
                                                 worst_margins(self.margins).items()}
        if self.decay is not None:
            worst["decay_rate_per_s"] = float(np.min(np.asarray(self.decay)))
        return worst

