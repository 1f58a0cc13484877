"""How far the paper's closed forms are from the exact model (numbers for docs/model.md).

Run: ``python examples/paper_vs_exact.py`` (about 10 s).  Prints markdown tables.
"""

import math

import numpy as np
from scipy.optimize import least_squares

from granshear.model import Closure, exact_limits, flow_curve, paper_limits, solve_cell, two_region


def limits_table(c: Closure) -> str:
    L, P = exact_limits(c), paper_limits(c)
    U_small, U_large = 1e-4 * L.U_c, 1e4 * L.U_c
    fc = flow_curve(c, [U_small, U_large])
    rows = [
        ("mu_d (large-U friction)", L.mu_d, P.mu_d, fc.friction[1]),
        ("zeta_d (x0 = zeta_d U^2)", L.zeta_d, P.zeta_d_printed, fc.wall_temperature[1] / U_large**2),
        ("zeta_d, paper's own steps", L.zeta_d, P.zeta_d_derived, math.nan),
        ("mu_W (small-U friction prefactor)", L.mu_W, P.mu_W, fc.friction[0] / U_small**L.exponent),
        ("zeta_W (x0 = zeta_W U^(2/beta))", L.zeta_W, P.zeta_W, fc.wall_temperature[0] / U_small**L.T_exponent),
        ("U_c (crossover speed, units c)", L.U_c, P.U_c, math.nan),
        ("mu_0 (qualitative Eq. friction_solide_0)", L.mu_d, P.mu_0, math.nan),
    ]
    out = ["| quantity | exact | paper | paper/exact | flow curve at 1e-4 or 1e4 U_c |",
           "|---|---|---|---|---|"]
    for name, ex, pa, num in rows:
        out.append(f"| {name} | {ex:.6g} | {pa:.6g} | {pa / ex:.4g} | "
                   f"{'' if math.isnan(num) else f'{num:.6g}'} |")
    out.append(f"\nT0 exponent at small U: exact 2/beta = {L.T_exponent:.4g}, "
               f"paper's Eq. (T0_VW) 1/beta = {P.T_exponent:.4g}.  J = {L.J:.6g} "
               f"(paper: 1/(2 beta - 1) = {1 / (2 * c.beta - 1):.6g}).")
    return "\n".join(out)


def two_region_fit(c: Closure, U: float, H: float) -> str:
    """Fit the two-region forms to the exact planar cell and report the residuals."""
    r = solve_cell(c, U, H)
    y = np.linspace(0, H, 161)
    V = r.sample(y, "velocity") / U
    s = r.sample(y, "fluctuation")
    s = s / s[0]

    def resid(p):
        d, yw, beta = p
        tr = two_region(d, min(max(yw, 0.0), H), H, beta)
        return np.concatenate([tr.velocity(y) - V, tr.fluctuation(y) - s])

    fit = least_squares(resid, [c.delta, 2.0, c.beta], bounds=([0.5, 0, 0.6], [50, H, 5]))
    d, yw, beta = fit.x
    res = resid(fit.x)
    n = len(y)
    return (f"exact cell U = {U:g}, H = {H:g} d: best two-region fit delta = {d:.4g} d "
            f"(closure delta = {c.delta:.4g} d), y_w = {yw:.3g} d, beta = {beta:.4g} "
            f"(closure beta = {c.beta:g}); max |V/U - fit| = {np.abs(res[:n]).max():.3g}, "
            f"max |dV/dV0 - fit| = {np.abs(res[n:]).max():.3g}")


def curvature_table(c: Closure) -> str:
    R, H = 51.0 / 0.75, 12.0 / 0.75   # the experiment in grain diameters
    out = ["| U | friction planar | annular | change | T0 change | max abs(V/U) change | max rel. deltaV change |",
           "|---|---|---|---|---|---|---|"]
    y = np.linspace(0, H, 161)
    for U in (0.05, 0.5, 2.0):
        p = solve_cell(c, U, H)
        a = solve_cell(c, U, H, inner_radius=R)
        dV = np.abs(a.sample(y, "velocity") - p.sample(y, "velocity")).max() / U
        ds = np.abs(a.sample(y, "fluctuation") / p.sample(y, "fluctuation") - 1).max()
        out.append(f"| {U:g} | {p.friction:.5g} | {a.friction:.5g} | "
                   f"{a.friction / p.friction - 1:+.2%} | "
                   f"{a.wall_temperature / p.wall_temperature - 1:+.2%} | {dV:.3g} | {ds:.2%} |")
    return "\n".join(out)


def main():
    c = Closure()
    print("## Closure", c.as_dict(), f"delta = {c.delta:.6g}, rho0 d^3 = {c.rho0d3:.6g}\n")
    print(limits_table(c))
    print()
    print(limits_table(Closure(beta=2.58, eta1=0.5, ell=8.0)))
    print()
    for U in (0.05, 0.5, 2.0):
        print("- " + two_region_fit(c, U, 16.0))
    print()
    print(curvature_table(c))


if __name__ == "__main__":
    main()
