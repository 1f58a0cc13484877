"""Cost of the semi-infinite quadratures (session 19): U(x0), flow curves, profiles.

Run:  git show 0c4a9fb:src/granshear/model/semi_infinite.py > /tmp/semi_old.py
      nice -n 19 python benchmarks/bench_quadrature.py [--old /tmp/semi_old.py]

Times (CPU, best of ``--repeat``) each call for the default closure and for beta = 5,
with this tree's ``granshear.model.semi_infinite`` and, given ``--old``, with another
version of that module loaded beside it (0c4a9fb: one 102-node tanh-sinh rule on
[0, 1] for U(x0) and V(s), a 64-node Gauss-Legendre rule per depth for y(s)).
"""

import argparse
import importlib.util
import sys
import time

import numpy as np

import granshear.model.semi_infinite as new
from granshear.model import Closure, solve_cell


def load(path):
    spec = importlib.util.spec_from_file_location("granshear.model._semi_bench_old", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def best(f, repeat):
    times = []
    for _ in range(repeat):
        t = time.process_time()
        f()
        times.append(time.process_time() - t)
    return min(times)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", help="path of another semi_infinite.py to compare with")
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args(argv)
    mods = {"this": new}
    if args.old:
        mods = {"old": load(args.old), "this": new}
    for beta in (1.75, 5.0):
        c = Closure(beta=beta)
        x0 = np.logspace(-6, 6, 1000)
        U = np.logspace(-4, 3, 1000)
        cases = [("speed_from_wall_temperature, 1000 x0",
                  lambda m: m.speed_from_wall_temperature(c, x0)),
                 ("flow_curve, 1000 U (table)", lambda m: m.flow_curve(c, U)),
                 ("flow_curve, 20 U (Newton)", lambda m: m.flow_curve(c, U[::50])),
                 ("profile U = 0.5, 201 points", lambda m: m.profile(c, 0.5)),
                 ("profile U = 30, 201 points", lambda m: m.profile(c, 30.0))]
        for name, fn in cases:
            ts = {k: best(lambda m=m: fn(m), args.repeat) for k, m in mods.items()}
            line = ", ".join(f"{k} {v * 1e3:.1f} ms" for k, v in ts.items())
            ratio = f" ({ts['this'] / ts['old']:.2f}x)" if "old" in ts else ""
            print(f"beta {beta}: {name}: {line}{ratio}")
    # solve_cell starts from the semi-infinite profile (scan=False: no state scan)
    t = best(lambda: solve_cell(Closure(), 0.5, 16.0, scan=False), args.repeat)
    print(f"solve_cell(Closure(), 0.5, 16, scan=False): {t * 1e3:.1f} ms (this tree)")


if __name__ == "__main__":
    main()
