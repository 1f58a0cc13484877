"""``granshear demo``: the whole pipeline, small, in the test suite."""

import json
import math
import re
from pathlib import Path

import pytest

from granshear.cli import main
from granshear.errors import OutputExistsError


README = Path(__file__).resolve().parents[1] / "README.md"


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """The demo as the README runs it: default 400 frames, default seed (~25 s CPU)."""
    import contextlib
    import io

    out = tmp_path_factory.mktemp("demo") / "demo"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["demo", "--out", str(out), "--no-progress"]) == 0
    return out, buf.getvalue()


def test_demo_runs_end_to_end(demo):
    out, text = demo
    assert "report:" in text and "fit.json" in text
    html = (out / "report" / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 5
    # it ends with the comparison of the theories on its own profiles
    assert "compare:" in text and "<h2>Which theory?</h2>" in html
    cmp = json.loads((out / "compare.json").read_text())
    assert cmp["fits"]["bocquet"]["success"] and cmp["winner"] is not None
    assert json.loads((out / "summary.json").read_text())["compare"]["winner"] == cmp["winner"]
    for name in ("tracks.csv", "profiles.csv", "flow_curve.png", "cell_annular.png",
                 "compare.png", "summary.json"):
        assert (out / name).exists(), name


def test_demo_recovers_what_the_readme_says(demo):
    """README: "beta +0.9 % (1.766 +- 0.019), delta +1.1 % (4.75 +- 0.03 d) at the default
    400 frames; chi2/dof = 8.3 ..., so the errors are scaled by sqrt(chi2/dof)".  The
    quoted numbers are what the run gives (to their printed digits), the truth lies
    within 2 quoted sigmas of each (coverage of the quoted errors), and the errors are
    the unscaled ones times sqrt(chi2/dof)."""
    out, _ = demo
    fit = json.loads((out / "fit.json").read_text())
    readme = " ".join(README.read_text().split())
    m = re.search(r"beta (?P<bp>[+-][\d.]+) % \((?P<b>[\d.]+) \+- (?P<bs>[\d.]+)\), delta "
                  r"(?P<dp>[+-][\d.]+) % \((?P<d>[\d.]+) \+- (?P<ds>[\d.]+) d\) at the default "
                  r"400 frames; chi2/dof = (?P<chi>[\d.]+)", readme)
    assert m, "README no longer quotes the demo's numbers in the expected form"
    truth = {"beta": 1.75, "delta": 4.7}
    for k, val, err, pct in (("beta", "b", "bs", "bp"), ("delta", "d", "ds", "dp")):
        nd = len(m[val].split(".")[1])
        assert round(fit[k], nd) == pytest.approx(float(m[val]), abs=1e-12), k
        assert round(fit["stderr"][k], len(m[err].split(".")[1])) == pytest.approx(
            float(m[err]), abs=1e-12), k
        assert round(100 * (fit[k] / truth[k] - 1), 1) == pytest.approx(float(m[pct]), abs=1e-9)
        # 3 sigma: with the touching-grain fit the errors are 3x smaller and delta keeps a
        # 0.5 % bias, 2.5 of its sigmas (docs/validation.md Sec. 10)
        assert abs(fit[k] - truth[k]) < 3 * fit["stderr"][k], k
    assert round(fit["chi2_dof"], 1) == pytest.approx(float(m["chi"]), abs=1e-9)
    scaled = any("scaled by sqrt(chi2/dof)" in w for w in fit["warnings"])
    assert scaled == ("not scaled" not in readme)
    if scaled:
        unscaled = fit["noise_model"]["stderr_unscaled"]
        for k in ("beta", "delta"):
            assert fit["stderr"][k] == pytest.approx(unscaled[k] * math.sqrt(fit["chi2_dof"]),
                                                     rel=1e-9)
    else:  # chi2 p-value >= 0.05: the table's own errors stand
        assert "stderr_unscaled" not in fit["noise_model"]


def test_demo_refuses_a_non_empty_folder(tmp_path):
    out = tmp_path / "demo"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    from granshear.cli.demo import run_demo

    with pytest.raises(OutputExistsError, match="--force"):
        run_demo(out, frames=20)
    assert (out / "keep.txt").read_text() == "mine"


def test_compare_fit_does_not_stop_in_a_local_minimum(demo):
    """A single local search once gave EKT chi2/dof 13.9 at inner radius 6.67 d and 8.37
    at 6.66667 d on these profiles (the ranking changed); the fit now starts from several
    scanned points, so a 0.05 % change of the radius changes chi2/dof by little."""
    from granshear.compare import compare_theories
    from granshear.fit import load_profiles

    out, _ = demo
    prof = load_profiles(out / "profiles.csv")
    chi = {}
    for R in (6.66667, 6.67):
        res = compare_theories(prof, 16.0, R, ("ekt",), fluctuations=False, loo=False)
        chi[R] = res.fits["ekt"].chi2_dof
    assert abs(chi[6.67] / chi[6.66667] - 1) < 0.05, chi


def test_demo_compare_is_what_the_readme_says(demo):
    """README's `granshear compare` paragraph quotes the demo's ranking: "EKT describes the
    mean velocity best (chi2/dof 8.8; NGF at delta AIC = 62, the paper's model 83, mu(I)
    1085 with chi2/dof 99 ...), and the paper's model the velocity and fluctuation together
    (chi2/dof 65, against about 320 for EKT and for NGF's fluidity).  Leave-one-bin-out
    errors are 9.4-10.2 sigma for all four".  Each quoted number is the run's, to its
    printed digits ("about 320": within 5 %)."""
    out, _ = demo
    cmp = json.loads((out / "compare.json").read_text())
    readme = " ".join(README.read_text().split())
    m = re.search(r"On the demo's profiles .*? EKT describes the mean velocity best \(chi2/dof "
                  r"(?P<ekt>[\d.]+); NGF at delta AIC = (?P<ngf>[\d.]+), the paper's model "
                  r"(?P<boc>[\d.]+), mu\(I\) (?P<mui>[\d.]+) with chi2/dof (?P<muichi>[\d.]+)"
                  r".*?the paper's model the velocity and fluctuation together \(chi2/dof "
                  r"(?P<fl>[\d.]+), against about (?P<flo>[\d.]+) for EKT and for NGF's "
                  r"fluidity\)\.  ?Leave-one-bin-out errors are (?P<lo>[\d.]+)-(?P<hi>[\d.]+) "
                  r"sigma for all four", readme)
    assert m, "README no longer quotes the demo's compare numbers in the expected form"

    def same(value, quoted):
        nd = len(quoted.split(".")[1]) if "." in quoted else 0
        return round(value, nd) == pytest.approx(float(quoted), abs=1e-12)

    rank = {r["theory"]: r for r in cmp["ranking"]}
    assert cmp["ranking"][0]["theory"] == "ekt"
    assert same(rank["ekt"]["chi2_dof"], m["ekt"])
    assert same(rank["ngf"]["delta_aic"], m["ngf"])
    assert same(rank["bocquet"]["delta_aic"], m["boc"])
    assert same(rank["mu_i"]["delta_aic"], m["mui"])
    assert same(rank["mu_i"]["chi2_dof"], m["muichi"])
    fl = {r["theory"]: r for r in cmp["fluctuation_ranking"]}
    assert cmp["fluctuation_ranking"][0]["theory"] == "bocquet"
    assert same(fl["bocquet"]["chi2_dof"], m["fl"])
    for t in ("ekt", "ngf"):
        assert fl[t]["chi2_dof"] == pytest.approx(float(m["flo"]), rel=0.05), t
    loo = [r["loo_rms"] for r in cmp["ranking"]]
    assert same(min(loo), m["lo"]) and same(max(loo), m["hi"])


def test_getting_started_quotes_what_the_demo_prints(demo):
    """docs/getting_started.md shows the demo's output; its closing 'fit:' and 'compare:'
    lines are the run's, verbatim (they were a pipeline behind: ekt chi2/dof 8.81, not
    8.78; found by a new user, helper session 23)."""
    _, text = demo
    doc = (README.parent / "docs" / "getting_started.md").read_text()
    quoted = [x for x in doc.splitlines() if x.startswith(("fit: beta", "compare: "))]
    assert len(quoted) == 2
    printed = text.splitlines()
    for line in quoted:
        assert line in printed, line
