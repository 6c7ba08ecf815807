"""Write the tissue input of spdep_localmoran.R (run once; the CSV is committed).

    python tests/reference/make_spdep_inputs.py

A 300-cell Voronoi contact graph with skewed (log-normal, spatially smoothed) values, so the
kurtosis term of the total-randomisation variance and the z_i-dependence of the conditional
moments both matter.
"""

from pathlib import Path

import numpy as np
import pandas as pd
from scipy import ndimage

from epitool import contacts
from epitool.synthetic import voronoi_tissue

here = Path(__file__).parent
lab = voronoi_tissue((300, 300), 300, seed=21)
ct = contacts(lab)
labels = np.unique(lab[lab > 0])
rng = np.random.default_rng(21)
field = ndimage.gaussian_filter(rng.normal(size=lab.shape), 12.0, mode="wrap")
x = np.exp(ndimage.mean(field, lab, labels) / field.std() + 0.5 * rng.normal(size=len(labels)))
pd.DataFrame({"id": labels, "x": x}).to_csv(here / "tissue_values.csv", index=False,
                                            float_format="%.17g")
ct[["focal", "neighbor"]].to_csv(here / "tissue_edges.csv", index=False)
