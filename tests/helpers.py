"""What several test files share: the synthetic truth their calibrations recover (not the paper's values, so that
no recovery test starts at the values that made the shipped data)."""

from __future__ import annotations

import numpy as np

from stzjax.params import STZParams

#: the parameters the synthetic recovery datasets are made with
TRUTH_PARAMS = STZParams(chi0=0.07, chi1_S=0.025, chi1_P=0.011, log10_p0=30.8, epsM=3.0e7)


def truth_alpha(p):
    """The truth's alpha(p) (1/s) at pressures p (Pa): a power law with exponent -0.7."""
    return 6.0e4 * (np.asarray(p) / 0.3e6) ** (-0.7)
