"""fit-model on profiles the exact model cannot describe says the fit is poor (helper
session 24, item 2: on the tutorial's profiles it printed chi2/dof 664 with errors as if
the fit described them)."""

import numpy as np
import pandas as pd

from granshear.fit_model import fit_closure
from granshear.model import Closure, solve_cell

H, U, C = 16.0, 0.5, 0.8


def test_a_poor_fit_warns_with_chi2_and_p_value_and_scales_the_errors():
    r = solve_cell(Closure(beta=1.75, eta1=1.0, ell=6.0), U, H)
    y = np.arange(0.5, H, 1.0)
    V, s = C * r.sample(y, "velocity"), C * r.sample(y, "fluctuation")
    ve, de = 0.01 * C * U + 0.02 * V, 0.02 * s
    # +-5 sigma alternating from bin to bin: no smooth profile follows it, chi2/dof >> 1
    zig = 5.0 * (-1.0) ** np.arange(y.size)
    table = pd.DataFrame({"y": y, "v": V + zig * ve, "dv_perp": s + zig * de,
                          "v_err": ve, "dv_perp_err": de})
    f = fit_closure(table, height=H, start=Closure(beta=1.5, ell=7.0, eta1=0.5),
                    U_over_c=0.3)
    assert f.chi2_dof > 10
    assert f.extra["p_value"] < 1e-6 and f.extra["errors_scaled_by_chi2"]
    poor = [w for w in f.extra["warnings"] if "does not describe" in w]
    assert poor and "chi2/dof" in poor[0] and "p " in poor[0], f.extra["warnings"]
    # the same fit on the clean table: errors not scaled, no warning
    clean = table.assign(v=V, dv_perp=s)
    g = fit_closure(clean, height=H, start=Closure(beta=1.5, ell=7.0, eta1=0.5),
                    U_over_c=0.3)
    assert g.extra["p_value"] > 0.05 and not g.extra["errors_scaled_by_chi2"]
    assert not [w for w in g.extra["warnings"] if "does not describe" in w]
